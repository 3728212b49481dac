"""The progress bar of a training run."""

from __future__ import annotations

from tqdm import tqdm


class Progress:
    """The tqdm bar of a run: frames, fps, return, OC, PC, and one line when other processes share
    the cores (with ``train.adapt_threads`` the update then uses fewer threads, see :mod:`imap.rl.cpu`);
    ``threads``: the update's threads on a quiet machine."""

    def __init__(self, total: int, initial: int, enabled: bool):
        self.bar = tqdm(total=total, initial=initial, unit="frame", disable=not enabled, dynamic_ncols=True)
        self.warned = False

    def show(self, n: int, row: dict, last: dict, load, threads: int) -> None:
        self.bar.update(n)
        post = dict(fps=f"{row['fps']:.0f}", ret=f"{last['episode_return']:.2f}",
                    OC=f"{last['object_coverage']:.2f}", PC=f"{last['position_coverage']:.2f}")
        if load.oversubscribed:
            post["shared"] = f"{load.others:.1f}/{load.cpus} cores"
            if not self.warned:
                self.warned = True
                how = (f"update threads lowered to {row['threads']}" if row["threads"] < threads else
                       "train.adapt_threads=true would lower the update's threads, not bitwise reproducibly")
                self.bar.write(f"imap-train: other processes use {load.others:.1f} of {load.cpus} cores: training "
                               f"is slower than on a quiet machine ({how}; 'threads' and 'cpu_others' in metrics.csv)")
        self.bar.set_postfix(**post)

    def close(self) -> None:
        self.bar.close()
