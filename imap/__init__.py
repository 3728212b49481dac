"""imap: interactive exploration for object-level mapping."""

from importlib import import_module


def lazy_getattr(package: str, where: dict[str, str]):
    """A module ``__getattr__`` (PEP 562) that imports ``name`` from ``where[name]`` on first use: the
    packages whose parts are heavy (Open3D, torch) keep their public names without importing them
    all (``imap.mapping``, ``imap.transforms``, ``imap.eval``)."""

    def __getattr__(name: str):
        if name in where:
            return getattr(import_module(where[name]), name)
        raise AttributeError(f"module {package!r} has no attribute {name!r}")

    return __getattr__
