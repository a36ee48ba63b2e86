"""``docs/cli.md`` lists every command and option exactly as ``--help`` does, and the
lists of formats, sources and units come from one place."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

import scorpio
from scorpio.pipeline.cli.app import main
from scorpio.pipeline.cli.docs import BEGIN, _app, commands, reference
from scorpio.pipeline.logs.catalog import CAN_READ_FORMATS, CAN_WRITE_FORMATS, UNITS

DOC = Path(__file__).parents[1] / "docs" / "cli.md"
OPTION = re.compile(r"(?<![\w-])(--?[a-zA-Z][\w-]*)")


def _help(argv: list[str], capsys: pytest.CaptureFixture) -> str:
    with pytest.raises(SystemExit) as exc:
        main([*argv, "--help"])
    assert not exc.value.code
    return capsys.readouterr().out


def _doc_sections() -> dict[str, str]:
    text = DOC.read_text().split(BEGIN)[1]
    parts = re.split(r"^### `([^`]+)`$", text, flags=re.M)
    return {parts[i].removeprefix("scorpio").strip(): parts[i + 1]
            for i in range(1, len(parts), 2)}


def test_generated_reference_is_current() -> None:
    text = DOC.read_text()
    assert BEGIN in text
    assert text.split(BEGIN)[1] == reference(_app()).split(BEGIN)[1], (
        "docs/cli.md is out of date: run python -m scorpio.pipeline.cli.docs docs/cli.md")


def test_every_command_and_option_as_help_prints(capsys: pytest.CaptureFixture) -> None:
    sections = _doc_sections()
    cmds = commands(_app())
    assert set(sections) == set(cmds)
    top = _help([], capsys)
    listed = re.findall(r"^  (\w[\w-]*)\s", top.split("Commands:")[1], flags=re.M)
    assert {c for c in cmds if c and " " not in c} == set(listed)
    for name in cmds:
        out = _help(name.split(), capsys)
        assert "<bool>" not in out, name
        body = out.split("Options:")[1].split("Commands:")[0]
        in_help = set(OPTION.findall(" ".join(line.split("  ")[1] if line.startswith("  ")
                                              and len(line.split("  ")) > 1 else ""
                                              for line in body.splitlines())))
        in_doc = set(OPTION.findall(" ".join(re.findall(r"^\| `([^`]+)` \|",
                                                        sections[name], flags=re.M))))
        assert in_help == in_doc, (name, in_help ^ in_doc)
        if name == "decode":
            assert {"--out", "--dbc", "--strict", "--no-progress", "--help"} <= in_help


def test_version(capsys: pytest.CaptureFixture) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code in (0, None)
    assert capsys.readouterr().out.strip() == f"scorpio {scorpio.__version__}"


def test_lists_have_one_source(capsys: pytest.CaptureFixture) -> None:
    sim = " ".join(_help(["simulate"], capsys).split())
    assert "CAN log format: " + ", ".join(CAN_WRITE_FORMATS) in sim
    dec = " ".join(_help(["decode"], capsys).split())
    assert " ".join(f".{f}" for f in CAN_READ_FORMATS) in dec
    text = DOC.read_text()
    assert ", ".join(f"`{u}`" for u in UNITS) in text
    assert "`--can-format` (" not in text
