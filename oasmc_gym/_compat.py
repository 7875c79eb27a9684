"""What differs between the supported Python versions (3.10 and later).

``tomllib`` is in the standard library from Python 3.11; on 3.10 the package
depends on ``tomli``, the same parser under its PyPI name (pyproject.toml's
``tomli; python_version < '3.11'``).
"""

from __future__ import annotations

import sys

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10 (tested by building a 3.10 wheel, see README)
    import tomli as tomllib

__all__ = ["tomllib"]
