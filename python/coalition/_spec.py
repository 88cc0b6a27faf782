"""Turning what a user passes as a spec (a path, TOML text or a dict) into TOML text."""

from __future__ import annotations

import json
import os
from typing import Any, Mapping, Union

from . import _native

SpecLike = Union[str, "os.PathLike[str]", Mapping[str, Any]]


def spec_toml(spec: SpecLike) -> str:
    """The TOML text of `spec`: a path to a `.toml` file, TOML text, or a dict shaped like
    the TOML (``{"env": {"coalitions": 1}, ...}``). The Rust parser validates it later,
    so every spec, whatever its form, gets the same field-naming errors."""
    if isinstance(spec, Mapping):
        return _native.spec_toml_from_json(json.dumps(dict(spec)))
    if isinstance(spec, os.PathLike):
        with open(spec, encoding="utf-8") as f:
            return f.read()
    if isinstance(spec, str):
        # TOML text always holds a newline or an `=`; a file name holds neither.
        if "\n" not in spec and "=" not in spec:
            with open(spec, encoding="utf-8") as f:
                return f.read()
        return spec
    raise TypeError(f"spec must be a path, TOML text or a dict (got {type(spec).__name__})")
