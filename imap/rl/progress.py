"""The progress bar of a training run."""

from __future__ import annotations

from tqdm import tqdm


class Progress:
    """The tqdm bar of a run: frames, fps, return, OC, PC, and one line when other processes share
    the cores (the update then uses fewer threads, see :mod:`imap.rl.cpu`)."""

    def __init__(self, total: int, initial: int, enabled: bool):
        self.bar = tqdm(total=total, initial=initial, unit="frame", disable=not enabled, dynamic_ncols=True)
        self.warned = False

    def show(self, n: int, row: dict, last: dict, load) -> None:
        self.bar.update(n)
        post = dict(fps=f"{row['fps']:.0f}", ret=f"{last['episode_return']:.2f}",
                    OC=f"{last['object_coverage']:.2f}", PC=f"{last['position_coverage']:.2f}")
        if load.oversubscribed:
            post["shared"] = f"{load.others:.1f}/{load.cpus} cores"
            if not self.warned:
                self.warned = True
                self.bar.write(f"imap-train: other processes use {load.others:.1f} of {load.cpus} cores: training "
                               f"is slower than on a quiet machine (update threads lowered to {row['threads']}; "
                               f"'threads' and 'cpu_others' in metrics.csv)")
        self.bar.set_postfix(**post)

    def close(self) -> None:
        self.bar.close()
