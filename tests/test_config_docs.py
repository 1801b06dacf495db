"""docs/configuration.md documents every configuration key apest accepts."""

from __future__ import annotations

import dataclasses
import re
import tomllib
from pathlib import Path

from apest.config import PROFILES, Config

DOC = (Path(__file__).resolve().parents[1] / "docs" / "configuration.md").read_text()


def _keys(obj: object) -> list[str]:
    out = []
    for f in dataclasses.fields(obj):  # type: ignore[arg-type]
        value = getattr(obj, f.name)
        if dataclasses.is_dataclass(value):
            out.extend(_keys(value))
        else:
            out.append(f.name)
    return out


def test_every_key_is_documented() -> None:
    cfg = Config()
    sections = [cfg.estimator, cfg.can, cfg.output, cfg.daemon]
    keys = [k for s in sections for k in _keys(s) if k != "wheels"]
    keys += [*cfg.inputs, "speed", "pressure", "axle", "side", "driven", "profile", "preset"]
    missing = [k for k in keys if f"`{k}`" not in DOC]
    assert not missing, f"undocumented keys: {missing}"


def _documented_defaults() -> dict[tuple[str, str], tuple[object, object]]:
    """(section, key) -> (default, thesis default) from the ``[estimator...]`` tables:
    the default column's first literal, and its ``(thesis: X)`` if it says one."""
    out: dict[tuple[str, str], tuple[object, object]] = {}
    section = None
    for line in DOC.splitlines():
        head = re.match(r"^#+ `\[estimator(?:\.(\w+))?\]`", line)
        if head:
            section = head.group(1) or ""
            continue
        if line.startswith("## "):
            section = None
        if section is None or not line.startswith("| `") or line.startswith("| `profile`"):
            continue
        row = re.match(r"^\| `(\w+)` \| `([^`]*)`(?: \(thesis: `([^`]*)`\))? \|", line)
        assert row is not None, f"a row this test cannot read: {line[:80]}"
        default = tomllib.loads(f"x = {row.group(2)}")["x"]
        thesis = default if row.group(3) is None else tomllib.loads(f"x = {row.group(3)}")["x"]
        out[(section, row.group(1))] = (default, thesis)
    return out


def test_the_documented_estimator_defaults_are_the_profiles() -> None:
    """Each default docs/configuration.md gives, and each thesis value it names, is what
    the profiles hold (a default changed in the code alone, or in the docs alone, fails)."""
    documented = _documented_defaults()
    assert len(documented) >= 50, len(documented)  # the [estimator...] tables were found
    for profile, col in (("default", 0), ("thesis", 1)):
        params = PROFILES[profile]
        for (section, key), values in documented.items():
            value = getattr(getattr(params, section) if section else params, key)
            if isinstance(value, tuple):
                value = list(value)  # weco.rules: a TOML array
            assert value == values[col], (profile, section, key, value, values[col])
