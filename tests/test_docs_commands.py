"""The commands a reader copies from a page exist as written: every `harness ...` line in a code
block of the README, docs/ and every curated README names a subcommand and options the CLI has,
with as many values as they take, and every `make TARGET` names a target of the Makefile. (Values
are not checked: a page's paths, like `results/trpo`, are the reader's.)"""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import click
import pytest
from test_docs_links import ROOT, pages

from harness.cli import main

FENCE = re.compile(r"^\s*(```|~~~)")
ENV = re.compile(r"^[A-Z_][A-Z0-9_]*=\S*$")


def code_lines(page: Path) -> list[str]:
    """The lines of a page's code blocks (fenced, or indented by four spaces after a blank line),
    a line ending in a backslash joined with the next."""
    lines, fenced, indented, held = [], False, False, ""
    previous_blank = True
    for raw in page.read_text().splitlines():
        if FENCE.match(raw):
            fenced = not fenced
            continue
        indented = not fenced and raw.startswith("    ") and (indented or previous_blank)
        previous_blank = not raw.strip()
        if fenced or indented:
            text = held + raw.strip()
            if text.endswith("\\"):
                held = text[:-1] + " "
                continue
            lines.append(text)
        held = ""
    return lines


def spans(page: Path, program: str) -> list[str]:
    """The code spans of a page's prose that begin with the program's name (`harness run ...`)."""
    return re.findall(rf"`({program} [^`]+)`", page.read_text())


def commands(page: Path, program: str) -> list[list[str]]:
    """The command lines of `program` in a page's code blocks, as words, environment settings and
    comments removed; lines with a `...` placeholder left out."""
    found = []
    for line in code_lines(page):
        try:
            words = shlex.split(line, comments=True)
        except ValueError:
            continue
        while words and ENV.match(words[0]):
            words = words[1:]
        if words[:1] == [program] and "..." not in words:
            found.append(words[1:])
    return found


def parse_error(words: list[str]) -> str | None:
    """Why the CLI refuses these words as a command (the options, their values' counts and the
    arguments' count; no value converted or checked, no callback run), or None."""
    try:
        ctx = main.make_context("harness", [], resilient_parsing=True)
        name, rest = (words[0], words[1:]) if words else ("", [])
        command = main.get_command(ctx, name)
        if command is None:
            return f"no subcommand {name!r}"
        sub = command.make_context(name, [], parent=ctx, resilient_parsing=True)
        sub.resilient_parsing = False  # the parse itself now raises what the CLI would
        _, extra, _ = command.make_parser(sub).parse_args(list(rest))
        if extra and not sub.allow_extra_args:
            return "unexpected extra arguments " + " ".join(extra)
    except click.UsageError as e:
        return e.format_message()
    return None


def names_error(words: list[str]) -> str | None:
    """For prose that names a command and its options (`harness evaluate --video`): why the CLI
    has no such subcommand or option, or None. Values are not asked for."""
    ctx = main.make_context("harness", [], resilient_parsing=True)
    if words[:1] and words[0].startswith("-"):
        command, name, rest = main, "harness", words
    else:
        name, rest = (words[0], words[1:]) if words else ("", [])
        command = main.get_command(ctx, name)
    if command is None:
        return f"no subcommand {name!r}"
    known = {o for p in command.params for o in p.opts + p.secondary_opts} | {"--help", "-h"}
    unknown = [w.split("=")[0] for w in rest if w.startswith("-") and w.split("=")[0] not in known]
    return f"{name} has no option {', '.join(unknown)}" if unknown else None


def make_targets() -> set[str]:
    return set(re.findall(r"^([A-Za-z0-9_-]+):", (ROOT / "Makefile").read_text(), re.M))


PAGES = [p for p in pages() if commands(p, "harness") or commands(p, "make") or spans(p, "harness")]


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_command_on_a_page_parses(page):
    """Catches: an option renamed or removed while a page still shows it, a subcommand that is
    gone, an option written without its value, and a make target that does not exist."""
    bad = [" ".join(w) + f": {why}" for w in commands(page, "harness") if (why := parse_error(w))]
    for span in spans(page, "harness"):
        words = [w for w in shlex.split(span)[1:] if w != "..."]
        if why := names_error(words):
            bad.append(f"`{span}`: {why}")
    targets = make_targets()
    bad += [" ".join(w) for w in commands(page, "make") if w and not w[0].startswith("-") and w[0] not in targets]
    assert bad == []


def test_the_checks_refuse_what_the_cli_refuses(tmp_path):
    """Catches: a parser that accepts anything (a planted page: a renamed option, a missing
    subcommand, an option without its value, an unknown make target; and a good command split
    over lines with a backslash, under an environment setting and a comment), and prose that
    names an option the command lacks."""
    page = tmp_path / "page.md"
    page.write_text(
        "```\n"
        "MUJOCO_GL=egl harness run --algos trpo \\\n    --envs point --steps 1k   # fine\n"
        "harness run --algo trpo\n"
        "harness nosuch\n"
        "harness run --steps\n"
        "harness run ... --dry-run\n"
        "make nosuchtarget\n"
        "```\n"
    )
    words = commands(page, "harness")
    assert words[0] == ["run", "--algos", "trpo", "--envs", "point", "--steps", "1k"]
    assert len(words) == 4  # the `...` line left out
    assert parse_error(words[0]) is None
    assert all(parse_error(w) for w in words[1:])
    assert [w for w in commands(page, "make") if w[0] not in make_targets()] == [["nosuchtarget"]]
    assert names_error(["evaluate", "--video"]) is None and names_error(["--version"]) is None
    assert "--vidoe" in names_error(["evaluate", "--vidoe"]) and "nosuch" in names_error(["nosuch"])


def test_the_defaults_in_help_and_docs_are_the_plan_s():
    """One source for defaults: `harness run --help` and docs/harness.md's option table show the
    plan's own (`harness.running.plan.DEFAULT_*`, the stall timeout, the attempts). Planted bug that fails
    it: a default restated as a literal in the CLI or the docs and changed in one place only."""
    from click.testing import CliRunner

    from harness.cli import main
    from harness.running import plan
    from harness.running.dask_cluster import DEFAULT_ATTEMPTS
    from harness.running.stopping import STALL_TIMEOUT

    wanted = {
        "--steps": plan.count_text(plan.DEFAULT_BUDGET),
        "--eval-every": plan.count_text(plan.DEFAULT_EVAL_EVERY),
        "--eval-episodes": str(plan.DEFAULT_EVAL_EPISODES),
        "--seeds N": str(plan.DEFAULT_SEEDS),
        "--stall-timeout": f"{STALL_TIMEOUT / 60:.0f}m",
    }
    docs = (ROOT / "docs/harness.md").read_text()
    rows = {line.split("|")[1].strip(): line.split("|")[2] for line in docs.splitlines() if line.startswith("| `--")}
    for option, value in wanted.items():
        (row,) = [cells for name, cells in rows.items() if f"`{option}" in name]
        assert value in row, (option, value, row)
    text = " ".join(CliRunner().invoke(main, ["run", "--help"]).output.split())
    for option, value in wanted.items():
        assert value in text.split(option.split()[0], 1)[1][:400], (option, value)
    assert f"[default: {DEFAULT_ATTEMPTS}]" in text.split("--max-attempts", 1)[1][:400]
