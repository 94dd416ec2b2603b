"""The documentation stays true: README.md and every docs/*.md page.

- Every relative link ``[text](path)``, ``[text](path#anchor)`` and ``[text](#anchor)`` resolves
  to a file in the repository and, with an anchor, to a heading of that file (GitHub's anchor
  rules). Absolute http(s) links are checked only for their shape.
- Every ``kilnd <subcommand>`` shown in inline code or on a line of a shell code block (also as
  ``.venv/bin/kilnd ...``) names a real subcommand, whose ``--help`` runs
  (``python -m kilnd.cli <subcommand> --help``, once per subcommand), and every ``--option``
  written after it in the same code span or line is one that ``--help`` lists.
- README.md stays one page and keeps the test command CI runs.

A failure lists every broken link or command with its file and line.
"""

from __future__ import annotations

import re
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from urllib.parse import unquote, urlparse

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
PAGES = [README, *sorted((ROOT / "docs").glob("*.md"))]
README_MAX_BYTES = 12_000

FENCE = re.compile(r"^\s*(```+|~~~+)\s*([\w+-]*)")
# Code blocks whose lines are commands (or their output); toml, json, python ... are not.
SHELL_BLOCKS = {"", "sh", "bash", "shell", "console", "text"}
CODE_SPAN = re.compile(r"(`+)((?:(?!\n[ \t]*\n)[^`]|(?!\1)`+)+?)\1")
LINK = re.compile(r"!?\[(?P<text>[^\]]*)\]\((?P<target><[^>]*>|[^)\s]*)(?:\s+\"[^\"]*\")?\)")
AUTOLINK = re.compile(r"<(https?://[^>\s]+)>")
REF_DEF = re.compile(r"^\s{0,3}\[[^\]]+\]:\s*(\S+)")
HEADING = re.compile(r"^\s{0,3}(#{1,6})\s+(.*?)\s*#*\s*$")
# `kilnd tail`, `.venv/bin/kilnd replay`, `/opt/kilnd/venv/bin/kilnd run`; not kilnd/io/..., kilnd.cli
# (and not `-g kilnd kilnd-tls/ca.pem`: a subcommand is a whole word)
COMMAND = re.compile(r"(?:^|(?<=[\s/(\"'`]))kilnd[ \t]+(?P<sub>[a-z][a-z0-9-]*)(?=[\s\"'`):,]|$)(?P<rest>.*)")
OPTION = re.compile(r"(?<![\w-])(--[a-z][a-z0-9-]*)")
SHELL_SEPARATOR = re.compile(r"\s\|\s|&&|\|\||;|\s&\s|\$\(|\)")


@dataclass(frozen=True)
class Where:
    page: Path
    line: int

    def __str__(self) -> str:
        return f"{self.page.relative_to(ROOT)}:{self.line}"


@dataclass(frozen=True)
class Piece:
    """A piece of a page: prose (code spans blanked), one code span, or one code-block line."""

    kind: str  # "prose", "span", "block"
    text: str
    where: Where


def pieces(page: Path):
    fence = None  # (marker, language) while inside a code block
    prose: list[tuple[int, str]] = []  # the lines since the last code block
    for n, line in enumerate(page.read_text(encoding="utf-8").splitlines(), start=1):
        m = FENCE.match(line)
        if fence is None and m:
            yield from _prose(page, prose)
            prose = []
            fence = (m.group(1)[0] * 3, m.group(2).lower())
            continue
        if fence is not None:
            if line.strip().startswith(fence[0]) and not line.strip().strip(fence[0][0]):
                fence = None
            elif fence[1] in SHELL_BLOCKS:
                yield Piece("block", line, Where(page, n))
            continue
        prose.append((n, line))
    yield from _prose(page, prose)


def _prose(page: Path, lines: list[tuple[int, str]]):
    """The code spans of some lines of prose (a span may run over a line break, not over a
    blank line), then each line with its spans blanked."""
    if not lines:
        return
    first = lines[0][0]
    text = "\n".join(line for _, line in lines)
    for span in CODE_SPAN.finditer(text):
        yield Piece("span", " ".join(span.group(2).split()), Where(page, first + text.count("\n", 0, span.start())))
    blanked = CODE_SPAN.sub(lambda s: "code" + "\n" * s.group(0).count("\n"), text)
    for i, line in enumerate(blanked.split("\n")):
        yield Piece("prose", line, Where(page, first + i))


# ---------------------------------------------------------------------------------------------
# links
# ---------------------------------------------------------------------------------------------
def github_anchor(heading: str) -> str:
    """The anchor GitHub gives a heading: its text lowercased, punctuation other than '-' and
    '_' dropped, spaces turned into '-'."""
    text = re.sub(r"!?\[([^\]]*)\]\([^)]*\)", r"\1", heading)  # a link's text only
    text = re.sub(r"<[^>]+>", "", text)  # inline HTML
    text = text.replace("`", "").strip().lower()
    text = re.sub(r"[^\w\- ]", "", text)
    return text.replace(" ", "-")


@cache
def anchors(page: Path) -> frozenset[str]:
    seen: dict[str, int] = {}
    out = set()
    fence = None
    for line in page.read_text(encoding="utf-8").splitlines():
        m = FENCE.match(line)
        if fence is None and m:
            fence = m.group(1)[0] * 3
            continue
        if fence is not None:
            if line.strip().startswith(fence) and not line.strip().strip(fence[0]):
                fence = None
            continue
        h = HEADING.match(line)
        if h:
            slug = github_anchor(h.group(2))
            n = seen.get(slug, 0)
            seen[slug] = n + 1
            out.add(slug if n == 0 else f"{slug}-{n}")
    return frozenset(out)


def links(page: Path):
    for p in pieces(page):
        if p.kind != "prose":
            continue
        for m in LINK.finditer(p.text):
            yield m.group("target").strip("<>"), p.where
        for m in AUTOLINK.finditer(p.text):
            yield m.group(1), p.where
        d = REF_DEF.match(p.text)
        if d:
            yield d.group(1).strip("<>"), p.where


def link_problem(page: Path, target: str) -> str | None:
    if not target:
        return "empty link"
    url = urlparse(target)
    if url.scheme in ("http", "https"):
        if not url.netloc or "." not in url.netloc or re.search(r"\s", target):
            return "malformed URL"
        return None
    if url.scheme == "mailto":
        return None if "@" in url.path else "malformed mailto"
    if url.scheme or target.startswith("//"):
        return f"unexpected scheme {url.scheme or '//'!r}"
    path, _, anchor = target.partition("#")
    dest = page if not path else (page.parent / unquote(path)).resolve()
    if not path.startswith("/") and ROOT not in (dest, *dest.parents):
        return "points outside the repository"
    if path.startswith("/") or not dest.exists():
        return f"no such file {path}"
    if anchor:
        if dest.suffix != ".md":
            return f"an anchor (#{anchor}) into a file that is not markdown"
        if unquote(anchor) not in anchors(dest):
            return f"no heading for #{anchor} in {dest.relative_to(ROOT)}"
    return None


def test_every_link_resolves():
    broken = []
    count = 0
    for page in PAGES:
        for target, where in links(page):
            count += 1
            problem = link_problem(page, target)
            if problem:
                broken.append(f"{where}: ({target}) {problem}")
    assert count > 0, "no links found: the link pattern is broken"
    assert not broken, "broken links in the docs:\n  " + "\n  ".join(broken)


def test_every_docs_page_is_linked_from_the_readme():
    linked = {(README.parent / t.partition("#")[0]).resolve() for t, _ in links(README) if "://" not in t}
    missing = [str(p.relative_to(ROOT)) for p in PAGES[1:] if p.resolve() not in linked]
    assert not missing, f"docs pages the README does not link to: {', '.join(missing)}"


def test_github_anchor_rules():
    assert github_anchor("Connecting a DCS: the OPC UA gateway") == "connecting-a-dcs-the-opc-ua-gateway"
    assert github_anchor("Slice R and C from geometry (eqs 1–2)") == "slice-r-and-c-from-geometry-eqs-12"
    assert github_anchor("The T7's watchdog") == "the-t7s-watchdog"
    assert github_anchor("The `kilnd init` command") == "the-kilnd-init-command"
    assert github_anchor("Safe state — causes") == "safe-state--causes"
    assert github_anchor("gil_switch_interval_s") == "gil_switch_interval_s"


# ---------------------------------------------------------------------------------------------
# commands
# ---------------------------------------------------------------------------------------------
def subcommands() -> set[str]:
    from kilnd.cli import COMMANDS

    return {"run", *COMMANDS}


def commands(page: Path):
    """(subcommand, options written after it, where) for every kilnd command the page shows."""
    for p in pieces(page):
        if p.kind == "prose":
            continue
        text = p.text.replace("\\|", "|")
        if p.kind == "block":
            text = re.split(r"(?:^|\s)#", text, maxsplit=1)[0]  # a shell comment is prose
        for m in COMMAND.finditer(text):
            rest = SHELL_SEPARATOR.split(m.group("rest"), maxsplit=1)[0]
            rest = re.split(r"(?<=[\s/])kilnd\s", rest, maxsplit=1)[0]  # the next command's own
            yield m.group("sub"), tuple(OPTION.findall(rest)), p.where


def _help(sub: str) -> tuple[int, str]:
    proc = subprocess.run(
        [sys.executable, "-m", "kilnd.cli", sub, "--help"], cwd=ROOT, capture_output=True, text=True, timeout=120
    )
    return proc.returncode, proc.stdout + proc.stderr


@pytest.fixture(scope="session")
def shown_commands():
    return [c for page in PAGES for c in commands(page)]


@pytest.fixture(scope="session")
def helps(shown_commands) -> dict[str, tuple[int, str]]:
    """``kilnd <sub> --help`` of every real subcommand the docs show, each run once."""
    subs = sorted({sub for sub, _, _ in shown_commands} & subcommands())
    with ThreadPoolExecutor(max_workers=4) as pool:
        return dict(zip(subs, pool.map(_help, subs)))


def test_every_command_shown_exists(shown_commands):
    assert len(shown_commands) > 10, "hardly any kilnd commands found: the command pattern is broken"
    known = subcommands()
    bad = [
        f"{where}: kilnd {sub}: no such subcommand (known: {', '.join(sorted(known))})"
        for sub, _, where in shown_commands
        if sub not in known
    ]
    assert not bad, "unknown kilnd commands in the docs:\n  " + "\n  ".join(bad)


def test_every_command_shown_has_working_help(helps):
    failed = [f"kilnd {sub} --help exited {rc}:\n{out[-2000:]}" for sub, (rc, out) in helps.items() if rc != 0]
    assert not failed, "\n".join(failed)


def test_every_option_shown_exists(shown_commands, helps):
    bad = []
    for sub, options, where in shown_commands:
        if sub not in helps or helps[sub][0] != 0:
            continue  # reported by the tests above
        text = helps[sub][1]
        for opt in options:
            if not re.search(rf"(?<![\w-]){re.escape(opt)}(?![\w-])", text):
                bad.append(f"{where}: kilnd {sub} {opt}: not an option of kilnd {sub}")
    assert not bad, "unknown options in the docs' kilnd commands:\n  " + "\n  ".join(bad)


# ---------------------------------------------------------------------------------------------
# the README
# ---------------------------------------------------------------------------------------------
def test_readme_is_one_page_with_the_ci_test_command():
    text = README.read_text(encoding="utf-8")
    size = len(text.encode("utf-8"))
    assert size <= README_MAX_BYTES, (
        f"README.md is {size} bytes; move reference material to docs/ (limit {README_MAX_BYTES})"
    )
    for cmd in ("bash scripts/run-sim.sh", "bash scripts/test.sh"):
        assert cmd in text, f"README.md no longer shows {cmd!r} (CI runs README's test command)"


# ---------------------------------------------------------------------------------------------
# paths
# ---------------------------------------------------------------------------------------------
# A path into this repository written in inline code: `kilnd/tools/replay.py`, `config/bench.toml`.
REPO_PATH = re.compile(r"^(?:kilnd|drivers|sim_hardware|config|scripts|benchmarks|systemd|tests|docs)/[\w./-]*[\w/]$")


def test_every_repository_path_shown_exists():
    bad = []
    for page in PAGES:
        for p in pieces(page):
            if p.kind != "span":
                continue
            text = p.text.strip()
            if REPO_PATH.match(text) and "*" not in text and not (ROOT / text).exists():
                bad.append(f"{p.where}: {text}: no such file or directory")
    assert not bad, "paths in the docs that do not exist:\n  " + "\n  ".join(bad)
