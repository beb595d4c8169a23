"""The README and docs/*.md: their links and images exist, and their commands' flags are real.

Every relative link and image target (resolved against the page; http(s), mailto and pure
``#anchor`` links skipped, ``#fragments`` stripped) must exist. Every ``--flag`` the pages show in
a command of ``train.py`` / ``jaxuam-train``, ``sweep_capacity.py`` / ``jaxuam-sweep``,
``python -m jaxuam.replay`` or ``python -m jaxuam.demo`` (in fenced and indented code blocks and
inline code spans) must be one of that command's parser. The parsers are built in-process; nothing
compiles.
"""

import json
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]

FENCE = re.compile(r"^```[^\n]*\n(.*?)^```[ \t]*$", re.M | re.S)
INLINE = re.compile(r"(?<!`)`([^`]+)`(?!`)")
INDENTED = re.compile(r"^ {4,}(\S.*)$", re.M)
LINK = re.compile(r"!?\[[^\]]*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
FLAG = re.compile(r"(?<![\w-])--[A-Za-z][\w-]*")
COMMANDS = {  # a command's words, as a pattern -> the parser that reads its flags
    "train": r"(?<![\w/.-])(?:train\.py|jaxuam-train)(?![\w.-])",
    "sweep": r"(?<![\w/.-])(?:sweep_capacity\.py|jaxuam-sweep)(?![\w.-])",
    "replay": r"-m\s+jaxuam\.replay(?![\w.])",
    "demo": r"-m\s+jaxuam\.demo(?![\w.])",
}
COMMAND = re.compile("|".join(f"(?P<{k}>{v})" for k, v in COMMANDS.items()))
END = re.compile(r"\s#\s|&&|\|\||[;|]")
"""Where a command in a code line stops: a comment, or the next command."""


def code_segments(text: str) -> list[str]:
    """Every piece of code of a page: lines of fenced and indented blocks, inline code spans."""
    out = []
    for m in FENCE.finditer(text):
        out += m.group(1).splitlines()
    prose = FENCE.sub("", text)
    out += INDENTED.findall(prose)
    out += [" ".join(m.group(1).split()) for m in INLINE.finditer(prose)]
    return out


def commands_in(segment: str) -> list[tuple[str, list[str]]]:
    """(command, its flags) of every command of ours in one piece of code."""
    found = []
    hits = list(COMMAND.finditer(segment))
    for i, m in enumerate(hits):
        stop = hits[i + 1].start() if i + 1 < len(hits) else len(segment)
        rest = segment[m.end():stop]
        end = END.search(rest)
        found.append((m.lastgroup, FLAG.findall(rest[:end.start()] if end else rest)))
    return found


@pytest.fixture(scope="module")
def known_flags() -> dict[str, set[str]]:
    """Each command's option strings, from its own parser."""
    from jaxuam import demo, replay
    from jaxuam.sweep import cli as sweep_cli
    from jaxuam.training import cli as train_cli

    parsers = {"train": train_cli.parser(), "sweep": sweep_cli.parser(),
               "replay": replay.parser(), "demo": demo.parser()}
    return {k: set(p._option_string_actions) for k, p in parsers.items()}


def unknown_flags(text: str, known: dict[str, set[str]]) -> list[str]:
    """``command --flag`` for every flag shown in ``text``'s commands that its parser lacks."""
    return [f"{cmd} {flag}" for seg in code_segments(text) for cmd, flags in commands_in(seg)
            for flag in flags if flag not in known[cmd]]


def test_pages_exist():
    names = {p.name for p in PAGES}
    assert {"README.md", "maps.md", "design.md", "history.md"} <= names


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_relative_link_and_image_exists(page):
    text = FENCE.sub("", page.read_text())
    text = INLINE.sub("", text)
    missing = []
    for target in LINK.findall(text):
        if re.match(r"(?i)(https?|mailto):", target) or target.startswith("#"):
            continue
        path = target.split("#", 1)[0]
        if not (page.parent / path).exists():
            missing.append(target)
    assert not missing, f"{page.name}: links to nothing: {missing}"


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_flag_shown_in_a_command_exists(page, known_flags):
    bad = unknown_flags(page.read_text(), known_flags)
    assert not bad, f"{page.name}: flags their command does not have: {bad}"


def test_the_checks_catch_what_they_should(known_flags, tmp_path):
    text = """
```bash
python train.py --stage ppz --no-such-flag 3   # --comment-flag is not the command's
python sweep_capacity.py --n 1..20 && python -m jaxuam.replay --bogus
```
    jaxuam-sweep --flights 10 --made-up
Prose `python -m jaxuam.demo --airspaces 10 --nope`, `train.py
--map FILE --wrong` and `python benchmarks/bench_train.py --repeats 3` (not a command of ours).
"""
    assert unknown_flags(text, known_flags) == [
        "train --no-such-flag", "replay --bogus", "sweep --made-up", "demo --nope", "train --wrong"]
    assert commands_in("jaxuam-train --stage free --target none") == [
        ("train", ["--stage", "--target"])]
    page = tmp_path / "page.md"
    page.write_text("[there](page.md#x) [nowhere](no/such.md) ![img](figures/none.png) "
                    "[web](https://example.org/x.md) [anchor](#top)\n")
    text = INLINE.sub("", FENCE.sub("", page.read_text()))
    targets = [t for t in LINK.findall(text)
               if not re.match(r"(?i)(https?|mailto):", t) and not t.startswith("#")]
    assert [t for t in targets if not (page.parent / t.split("#")[0]).exists()] == [
        "no/such.md", "figures/none.png"]


def test_the_example_map_of_maps_md_reads_and_holds_every_kind(tmp_path):
    from jaxuam.maps.geojson import KINDS, read_map

    text = (ROOT / "docs" / "maps.md").read_text()
    block = re.search(r"^```json\n(.*?)^```", text, re.M | re.S)
    assert block, "docs/maps.md shows no ```json example map"
    data = json.loads(block.group(1))
    assert {f["properties"]["kind"] for f in data["features"]} == set(KINDS)
    path = tmp_path / "example.geojson"
    path.write_text(block.group(1))
    m = read_map(path)
    assert len(m.vertiports) >= 2 and len(m.ppz) and len(m.static) and len(m.dyn_a)


def test_help_says_each_default_once_and_names_its_command():
    from jaxuam import demo, replay
    from jaxuam.training import cli as train_cli

    target = next(a for a in train_cli.parser()._actions if "--target" in a.option_strings)
    help_text = train_cli.parser().format_help()
    assert target.help.count("(default") == 1 and "(default: stage)" not in help_text
    placement = next(a for a in replay.parser()._actions if "--placement" in a.option_strings)
    assert placement.help
    assert demo.parser().prog == "python -m jaxuam.demo"
    assert demo.parser().format_usage().startswith("usage: python -m jaxuam.demo")
