"""The learned state's fingerprint covers every DBC a configuration merges."""

from __future__ import annotations

from pathlib import Path

from apest.config import BUILTIN_DBC, parse_config
from apest.daemon.state import differing_parts, fingerprint


def test_a_change_in_the_second_dbc_changes_the_fingerprint(tmp_path: Path) -> None:
    extra = tmp_path / "extra.dbc"
    extra.write_text('VERSION ""\n\nNS_ :\n\nBS_:\n\nBU_: X\n')
    text = f'[can]\ndbc = ["{BUILTIN_DBC}", "{extra}"]\n'
    config = parse_config(text, base_dir=tmp_path)
    before = fingerprint(config)
    extra.write_text('VERSION "2"\n\nNS_ :\n\nBS_:\n\nBU_: X\n')  # the file is read again
    assert fingerprint(config) != before
    other = parse_config(f'[can]\ndbc = ["{BUILTIN_DBC}"]\n', base_dir=tmp_path)
    assert differing_parts(config, other) == ["dbc_sha256"]
