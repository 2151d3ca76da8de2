"""The package version: a leaf module, so that the store and the writers can stamp rows and
files with it without importing the package (``asestiff.__version__`` is this one)."""

__version__ = "0.9.0.dev0"


def code_digest():
    """16 hex digits of the SHA-256 of the package's Python sources (their paths and bytes).

    What a pickled object depends on beyond the version string: a checkpoint keeps whole
    paths (calculators, lists, optimizer state), and code that changed between two
    commits of one development version may not read them back the same way.
    """
    global _DIGEST
    if _DIGEST is None:
        import hashlib
        import os

        root = os.path.dirname(os.path.abspath(__file__))
        digest = hashlib.sha256()
        for folder, dirs, files in os.walk(root):
            dirs[:] = sorted(d for d in dirs if d != "__pycache__")
            for name in sorted(files):
                if name.endswith(".py"):
                    path = os.path.join(folder, name)
                    digest.update(os.path.relpath(path, root).encode())
                    with open(path, "rb") as f:
                        digest.update(f.read())
        _DIGEST = digest.hexdigest()[:16]
    return _DIGEST


_DIGEST = None
