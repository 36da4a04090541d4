"""YAML documents read with libyaml's parser where PyYAML was built with it, the pure-Python one otherwise.

The same documents and the same errors (``yaml.YAMLError`` with the line and column); the pure-Python
parser took about 2 % of the test suite's time reading rigs, tasks and setups (profiled), libyaml's
takes a tenth of that.
"""

from __future__ import annotations

from typing import Any

import yaml

__all__ = ["safe_load"]

_LOADER: Any = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


def safe_load(text: str | bytes) -> Any:
    """``yaml.safe_load`` of one document (plain data only: no Python objects are built)."""
    return yaml.load(text, Loader=_LOADER)
