"""The compiled kernels, moved into a package (its modules follow in the next commit)."""

from . import plant as _plant

globals().update({k: v for k, v in vars(_plant).items() if not k.startswith("__")})
