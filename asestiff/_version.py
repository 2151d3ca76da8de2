"""The package version: a leaf module, so that the store and the writers can stamp rows and
files with it without importing the package (``asestiff.__version__`` is this one)."""

__version__ = "0.9.0.dev0"
