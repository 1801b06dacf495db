"""The docs a user reads work from a clone: links resolve, and the interface reference is whole.

Links: in README.md, DEVELOPERS.md and docs/*.md, every ``[text](target)``,
``![alt](target)`` and reference definition ``[label]: target`` outside code
(fenced blocks and inline code spans) is checked. A target with a scheme
(``https:``, ``mailto:``) is external and not fetched. Any other target is a path
relative to the file that links it; it must name a file or directory inside the
repository that a clone has (not one .gitignore leaves out, such as ``out/``), and
its ``#anchor``, if any, a heading of that file as GitHub slugs it: the heading's
text, lower case, punctuation dropped, each space a hyphen, ``-1``, ``-2`` for a
repeated heading (``#L12`` line anchors for other files).

docs/interface.md is apest's own interface reference (the CAN layout, the command
line, the report, the exit codes): it names every message and signal of
dbc/apest.dbc, every sub-command and option, and every key of the replay report,
so a signal, an option or a key added to apest without its line there fails here.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
from collections.abc import Callable, Iterable
from pathlib import Path
from urllib.parse import unquote

import cantools
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

ROOT = Path(__file__).resolve().parents[1]
INTERFACE = ROOT / "docs" / "interface.md"
DOCS = [ROOT / "README.md", ROOT / "DEVELOPERS.md", *sorted((ROOT / "docs").glob("*.md"))]

Ignored = Callable[[list[Path]], set[Path]]

_FENCE = re.compile(r"^ {0,3}(`{3,}|~{3,})")
_CODE_SPAN = re.compile(r"(?<!`)(`+)(?!`)(.+?)(?<!`)\1(?!`)")
_ATX = re.compile(r"^ {0,3}(#{1,6})(?:[ \t]+(.*?))?(?:[ \t]+#+)?[ \t]*$")
_SETEXT = re.compile(r"^ {0,3}(=+|-+)[ \t]*$")
# [text](target "title"): text may hold one level of brackets, target balanced parentheses
_INLINE_LINK = re.compile(
    r"!?\[(?:[^\[\]]|\[[^\[\]]*\])*\]"
    r"\(\s*(<[^<>\n]*>|(?:[^\s()]|\([^\s()]*\))*)(?:\s+(?:\"[^\"]*\"|'[^']*'|\([^)]*\)))?\s*\)"
)
_REF_DEF = re.compile(r"^ {0,3}\[([^\]]+)\]:\s*(<[^<>]*>|\S+)")
_HTML_ID = re.compile(r"<a\s+(?:name|id)=\"([^\"]+)\"", re.IGNORECASE)
_SCHEME = re.compile(r"^[A-Za-z][A-Za-z0-9+.-]*:")
_LINE_ANCHOR = re.compile(r"^L\d+(?:-L\d+)?$")


def prose_lines(text: str) -> list[tuple[int, str]]:
    """(line number, line) outside fenced code blocks; fences themselves are left out."""
    out: list[tuple[int, str]] = []
    fence: str | None = None
    for n, line in enumerate(text.splitlines(), start=1):
        m = _FENCE.match(line)
        if fence is None:
            if m:
                fence = m.group(1)
                continue
            out.append((n, line))
        elif (
            m
            and m.group(1)[0] == fence[0]
            and len(m.group(1)) >= len(fence)
            and not line.strip().lstrip(fence[0])
        ):
            fence = None
    return out


def _rendered(heading: str) -> str:
    """A heading's text as GitHub renders it: code spans, links and emphasis reduced to text."""
    s = _CODE_SPAN.sub(lambda m: m.group(2).strip(), heading)
    s = re.sub(r"!?\[([^\]]*)\]\([^)]*\)", r"\1", s)
    s = re.sub(r"<[^>]+>", "", s)
    return s.replace("*", "")


def slug(heading: str) -> str:
    """GitHub's anchor of a heading (github-slugger): lower case, keep letters, digits,
    ``_``, ``-`` and spaces, then each space becomes a hyphen.

    >>> slug("The live daemon: `apest run`")
    'the-live-daemon-apest-run'
    """
    s = _rendered(heading).strip().lower()
    s = re.sub(r"[^\w\- ]", "", s)
    return s.replace(" ", "-")


def anchors(text: str) -> set[str]:
    """Every anchor a GitHub page of this markdown has: heading slugs, repeats numbered."""
    seen: dict[str, int] = {}
    out: set[str] = set()
    prev: str | None = None
    for _, line in prose_lines(text):
        heading = None
        if (m := _ATX.match(line)) is not None:
            heading = m.group(2) or ""
        elif prev and (m := _SETEXT.match(line)) is not None and not _ATX.match(prev):
            heading = prev.strip()
        prev = line if line.strip() else None
        out.update(_HTML_ID.findall(line))
        if heading is None:
            continue
        base = slug(heading)
        n = seen.get(base, 0)
        seen[base] = n + 1
        out.add(base if n == 0 else f"{base}-{n}")
    return out


def links(text: str) -> list[tuple[int, str]]:
    """(line number, target) of every link outside code."""
    out: list[tuple[int, str]] = []
    for n, line in prose_lines(text):
        bare = _CODE_SPAN.sub(lambda m: " " * len(m.group(0)), line)
        for m in _INLINE_LINK.finditer(bare):
            out.append((n, m.group(1)))
        if (m := _REF_DEF.match(bare)) is not None:
            out.append((n, m.group(2)))
    return out


def git_ignored(root: Path) -> Ignored:
    """The paths .gitignore keeps out of a clone (by ``git check-ignore``); without git,
    or outside a work tree, none."""
    git = shutil.which("git")

    def ignored(paths: list[Path]) -> set[Path]:
        if git is None or not paths or not (root / ".git").exists():
            return set()
        res = subprocess.run(
            [git, "-C", str(root), "check-ignore", "--stdin", "-z"],
            input="\0".join(str(p) for p in paths) + "\0",
            capture_output=True,
            text=True,
            check=False,
        )
        return {Path(p) for p in res.stdout.split("\0") if p}

    return ignored


def problems(text: str, md: Path, root: Path, ignored: Ignored | None = None) -> list[str]:
    """What is wrong with the links of ``text`` (the content of ``md``): one line each."""
    out: list[str] = []
    local: list[tuple[str, Path]] = []
    where = md.relative_to(root) if md.is_relative_to(root) else md
    for n, raw in links(text):
        target = raw[1:-1] if raw.startswith("<") and raw.endswith(">") else raw
        if not target or _SCHEME.match(target) or target.startswith("//"):
            continue  # external (or empty): not fetched
        path_part, _, anchor = target.partition("#")
        path_part, anchor = unquote(path_part), unquote(anchor)
        say = f"{where}:{n}: ({raw})"
        if path_part.startswith("/"):
            out.append(f"{say}: an absolute path; link relative to {where}")
            continue
        dest = Path(os.path.normpath(md.parent / path_part)) if path_part else md
        if not dest.is_relative_to(root):
            out.append(f"{say}: outside the repository ({dest})")
            continue
        try:
            exists = dest.exists()
        except OSError as exc:  # a name too long for the file system, say
            out.append(f"{say}: not a usable path ({exc.strerror})")
            continue
        if not exists:
            out.append(f"{say}: no such file in the repository")
            continue
        local.append((say, dest))
        if not anchor:
            continue
        if dest.is_dir():
            out.append(f"{say}: #{anchor} on a directory")
        elif dest.suffix.lower() in (".md", ".markdown"):
            if anchor not in anchors(dest.read_text(encoding="utf-8")):
                out.append(f"{say}: {dest.relative_to(root)} has no heading #{anchor}")
        elif not _LINE_ANCHOR.match(anchor):
            out.append(f"{say}: #{anchor} is not a line anchor (#L12) of a file")
    if ignored is not None and local:
        left_out = ignored([d for _, d in local])
        out += [
            f"{say}: ignored by .gitignore, a clone has no {d}" for say, d in local if d in left_out
        ]
    return out


# -- the docs of the repository -------------------------------------------------------


@pytest.mark.parametrize("md", DOCS, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_relative_link_resolves(md: Path) -> None:
    found = problems(md.read_text(encoding="utf-8"), md, ROOT, git_ignored(ROOT))
    assert not found, "broken links:\n" + "\n".join(found)


def test_the_docs_are_found() -> None:
    names = {p.name for p in DOCS}
    assert {"README.md", "DEVELOPERS.md", "interface.md", "configuration.md"} <= names


def test_no_doc_sends_the_reader_to_a_contract_outside_the_repo() -> None:
    """CONTRACT.md is the spec apest is built to, not in the repo: docs, help texts and
    docstrings point to docs/interface.md instead."""
    files = [*DOCS, *sorted((ROOT / "apest").rglob("*.py"))]
    naming = [str(p.relative_to(ROOT)) for p in files if "CONTRACT.md" in p.read_text("utf-8")]
    assert not naming, f"these still point to CONTRACT.md: {naming}"


def test_readme_links_the_interface_reference() -> None:
    targets = {t for _, t in links((ROOT / "README.md").read_text(encoding="utf-8"))}
    assert any(t.partition("#")[0] == "docs/interface.md" for t in targets)


# -- the checker finds what is broken (a repository in tmp_path) ------------------------


def _repo(tmp_path: Path, readme: str) -> Path:
    (tmp_path / "docs").mkdir()
    (tmp_path / "docs" / "guide.md").write_text(
        "# Guide\n\n## Set up `apest run`\n\n## FAQ\n\n## FAQ\n\nOther title\n-----------\n",
        encoding="utf-8",
    )
    (tmp_path / "src").mkdir()
    (tmp_path / "src" / "tool.py").write_text("x = 1\n", encoding="utf-8")
    (tmp_path / "README.md").write_text(readme, encoding="utf-8")
    return tmp_path / "README.md"


def _broken(tmp_path: Path, readme: str) -> list[str]:
    md = _repo(tmp_path, readme)
    return problems(md.read_text(encoding="utf-8"), md, tmp_path)


def test_good_links_pass(tmp_path: Path) -> None:
    readme = (
        "# Top\n\nSee [the guide](docs/guide.md), [setup](docs/guide.md#set-up-apest-run),\n"
        "[faq 2](docs/guide.md#faq-1), [setext](docs/guide.md#other-title),\n"
        "[code](src/tool.py#L1), [dir](src/), [self](#top), ![img](<docs/guide.md>)\n"
        '[titled](docs/guide.md "the guide") and [web](https://example.invalid/x.md).\n\n'
        "[ref]: docs/guide.md#faq\n"
    )
    assert _broken(tmp_path, readme) == []


@pytest.mark.parametrize(
    ("link", "why"),
    [
        ("[gone](docs/missing.md)", "no such file"),
        ("[anchor](docs/guide.md#no-such-heading)", "has no heading #no-such-heading"),
        ("[third faq](docs/guide.md#faq-2)", "has no heading #faq-2"),
        ("[self](#nowhere)", "has no heading #nowhere"),
        ("[outside](../shared/CONTRACT.md)", "outside the repository"),
        ("[absolute](/docs/guide.md)", "an absolute path"),
        ("[dir anchor](src/#x)", "on a directory"),
        ("[line](src/tool.py#main)", "not a line anchor"),
        ("[ref]: docs/missing.md", "no such file"),
        ("![image](docs/missing.png)", "no such file"),
    ],
)
def test_a_broken_link_is_named_with_its_line(tmp_path: Path, link: str, why: str) -> None:
    found = _broken(tmp_path, f"# Top\n\nintro\n{link}\n")
    assert len(found) == 1, found
    assert found[0].startswith("README.md:4: (") and why in found[0], found


def test_links_in_code_are_not_links(tmp_path: Path) -> None:
    readme = (
        "# Top\n\n`[a](missing1.md)` and ``[b](missing2.md)``\n\n"
        "```toml\n[c](missing3.md)\n# not a heading\n```\n\n"
        "~~~~\n[d](missing4.md)\n~~~\n~~~~\n"
        "[e](missing5.md)\n"
    )
    found = _broken(tmp_path, readme)
    assert [f.split(": (")[1].split(")")[0] for f in found] == ["missing5.md"]


def test_headings_in_code_are_not_anchors() -> None:
    text = "# Real\n\n```sh\n# truck.toml\n```\n"
    assert anchors(text) == {"real"}


def test_a_link_to_an_ignored_file_is_named(tmp_path: Path) -> None:
    md = _repo(tmp_path, "# Top\n\n[figure](out/demo.png) and [guide](docs/guide.md)\n")
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "demo.png").write_bytes(b"")
    out_dir = tmp_path / "out"
    found = problems(
        md.read_text(encoding="utf-8"),
        md,
        tmp_path,
        lambda paths: {p for p in paths if p.is_relative_to(out_dir)},
    )
    assert len(found) == 1 and "(out/demo.png)" in found[0] and ".gitignore" in found[0]


def test_git_says_what_a_clone_leaves_out(tmp_path: Path) -> None:
    git = shutil.which("git")
    assert git is not None, "the link check asks git what .gitignore leaves out"
    subprocess.run([git, "init", "-q", str(tmp_path)], check=True)
    (tmp_path / ".gitignore").write_text("/out/\n", encoding="utf-8")
    paths = [tmp_path / "out" / "demo.png", tmp_path / "docs" / "out.md", tmp_path / "README.md"]
    assert git_ignored(tmp_path)(paths) == {tmp_path / "out" / "demo.png"}


# GitHub's anchors of headings like those in docs/ (as github.com renders them)
@pytest.mark.parametrize(
    ("heading", "anchor"),
    [
        ("The live daemon: `apest run`", "the-live-daemon-apest-run"),
        (
            "`[estimator.derivative]` (thesis ch. 6.2, eq. 36)",
            "estimatorderivative-thesis-ch-62-eq-36",
        ),
        ('1. The thesis method (`profile = "thesis"`)', "1-the-thesis-method-profile--thesis"),
        ("Load (bench/daemon_load.py)", "load-benchdaemon_loadpy"),
        ('J1939 "no value"', "j1939-no-value"),
        ("Default `jerk_psd = 0.002` m^2/s^5, and why", "default-jerk_psd--0002-m2s5-and-why"),
        (
            "Fleet runs: `apest fleet`, the fast replay, and Dask",
            "fleet-runs-apest-fleet-the-fast-replay-and-dask",
        ),
        ("A [linked](x.md) **bold** title", "a-linked-bold-title"),
        ("Exit codes", "exit-codes"),
    ],
)
def test_slug_follows_github(heading: str, anchor: str) -> None:
    assert slug(heading) == anchor


@settings(max_examples=300, deadline=None)
@given(st.text(alphabet=st.sampled_from(list("[]()<>#`~!:/. -_aZ1\n\"'*=|")), max_size=300))
def test_the_checker_never_crashes(text: str) -> None:
    found = problems(text, ROOT / "README.md", ROOT)
    assert all(isinstance(f, str) and f.startswith("README.md:") for f in found)
    assert all(re.fullmatch(r"[\w-]*", a) for a in anchors(text) if not _HTML_ID.search(text))


# -- docs/interface.md names the whole interface ----------------------------------------


def _missing(names: Iterable[str], pattern: str = "`{}`") -> list[str]:
    doc = INTERFACE.read_text(encoding="utf-8")
    return sorted({n for n in names if pattern.format(n) not in doc})


def test_interface_names_every_message_and_signal_of_the_dbc() -> None:
    db = cantools.database.load_file(str(ROOT / "dbc" / "apest.dbc"))
    names = [m.name for m in db.messages] + [s.name for m in db.messages for s in m.signals]
    ids = [f"0x{m.frame_id:08X}" for m in db.messages]
    assert _missing(names) == []
    assert _missing(ids, "{}") == []


def _subcommands() -> dict[str, argparse.ArgumentParser]:
    from apest.cli import build_parser

    parser = build_parser()
    subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    return dict(subs[0].choices)


def test_interface_names_every_command_and_option() -> None:
    commands = _subcommands()
    assert {"replay", "run", "simulate"} <= set(commands)
    assert _missing(commands, "apest {}") == []
    options = [
        max(a.option_strings, key=len)
        for p in commands.values()
        for a in p._actions
        if a.option_strings and "--help" not in a.option_strings
    ]
    doc = INTERFACE.read_text(encoding="utf-8")
    # in a table as `--strict` or `--config FILE`, not only as a prefix (`--out` of `--out-log`)
    undocumented = [o for o in options if not re.search(f"`{re.escape(o)}[` ,]", doc)]
    assert undocumented == []


def test_interface_names_every_key_of_the_report(tmp_path: Path) -> None:
    from apest.config import Config
    from apest.core.event import REJECT_REASONS, EventResult, WheelState
    from apest.engine import Engine
    from apest.io.logformats import BadLine
    from apest.replay.report import ReplayResult, build_report

    config = Config()
    events = [
        EventResult(
            wheel="FL",
            t=12.0,
            t_start=11.5,
            t_end=14.0,
            accepted=True,
            pressure_bar=0.41,
            estimate_bar=0.405,
            rule=1,
        ),
        EventResult(wheel="FL", t=22.0, t_start=21.5, t_end=24.0, accepted=False, reason="turning"),
    ]
    result = ReplayResult(report={}, events=events, bad_lines=[BadLine(3, "x", "garbage")])
    report = build_report(tmp_path / "drive.log", config, Engine(config), result)
    keys = set(report) | set(report["decode"]) | set(report["bad_line_examples"][0])
    fl = report["wheels"]["FL"]
    keys |= set(fl) | set(fl["observations"][0]) | set(fl["rejected_events"][0])
    assert _missing(keys) == []
    assert _missing(REJECT_REASONS) == []
    assert _missing(s.label for s in WheelState) == []
