"""The documentation tells the truth about the code it describes.

- docs/configuration.md lists every key of every table with its actual default and range, as
  the dataclasses give them (docs/design.md §4: every key has a documented default);
- the README's minimal ``gateway.toml`` is a configuration vdyn loads, with the values it shows;
- the README's commands table has a row for every ``vdyn`` command and names every option of it;
- every relative link of README.md and docs/*.md points at a file (and heading) the repository
  holds, and no file cites a document the repository does not hold;
- the README stays an entry point (at most 250 lines).
"""

from __future__ import annotations

import argparse
import dataclasses
import re
import subprocess
import tomllib
from pathlib import Path

import pytest
from vdyn.estimator.bounds import bound_of
from vdyn.estimator.params import CORNERS, EstimatorConfig, Geometry, VehicleParams

from vdyn.cli import build_parser
from vdyn.config import (
    CAN_BITRATE,
    DEFAULT_CAN,
    ChecksConfig,
    GatewayConfig,
    SensorConfig,
    ZenohConfig,
    load_config,
)

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
CONFIGURATION = ROOT / "docs" / "configuration.md"
PAGES = [README, *sorted((ROOT / "docs").glob("*.md"))]
TABLES = {"estimator": EstimatorConfig, "vehicle": VehicleParams, "vehicle.geometry": Geometry,
          "zenoh": ZenohConfig, "gateway": GatewayConfig, "checks": ChecksConfig,
          "sensors": SensorConfig}
README_MAX_LINES = 250


# --- the configuration reference ----------------------------------------------------------------

def _toml(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return f'"{v}"'
    if isinstance(v, tuple):
        return "[" + ", ".join(_toml(x) for x in v) + "]"
    return repr(v)


def _range(f: dataclasses.Field) -> str:
    bound = bound_of(f)
    return f"`{bound.text()}`" if bound is not None else "—"


def expected_reference() -> list[str]:
    """The reference table's rows, built from the dataclasses and their bounds (and ``[can]``'s
    defaults and bitrate range)."""
    can_range = {"bitrate": f"`[{CAN_BITRATE[0]}, {CAN_BITRATE[1]}] bit/s`"}
    rows = [f"| `[can]` | `{key}` | `{_toml(value)}` | {can_range.get(key, '—')} |"
            for key, value in DEFAULT_CAN.items()]
    for table, cls in TABLES.items():
        default = cls()
        rows += [f"| `[{table}]` | `{f.name}` | `{_toml(getattr(default, f.name))}` | "
                 f"{_range(f)} |" for f in dataclasses.fields(cls)]
    return rows


def test_the_configuration_reference_is_the_dataclasses():
    documented = re.findall(r"^\| `\[[\w.]+\]` \| .*$", CONFIGURATION.read_text(encoding="utf-8"),
                            flags=re.M)
    expected = expected_reference()
    missing = [row for row in expected if row not in documented]
    extra = [row for row in documented if row not in expected]
    assert documented == expected, (
        f"{CONFIGURATION.relative_to(ROOT)}: the reference table differs from the dataclasses "
        f"(missing or changed: {missing}; not a key or not its default: {extra}). "
        "Expected rows:\n" + "\n".join(expected))


# --- the README's example and commands ----------------------------------------------------------

def _readme_toml() -> str:
    text = README.read_text(encoding="utf-8")
    section = text.split("## A minimal `gateway.toml` for a car", 1)[1]
    return re.search(r"```toml\n(.*?)```", section, flags=re.S).group(1)


def test_the_readme_gateway_toml_loads_with_the_values_it_shows(tmp_path):
    path = tmp_path / "gateway.toml"
    path.write_text(_readme_toml(), encoding="utf-8")
    config = load_config(path)
    shown = tomllib.loads(_readme_toml())
    assert {k: config.can[k] for k in shown["can"]} == shown["can"]
    for key, value in shown["estimator"].items():
        assert getattr(config.estimator, key) == value, key
    vehicle = shown["vehicle"]
    for corner, params in zip(CORNERS, config.corners, strict=True):
        for key in (k for k, v in vehicle.items() if not isinstance(v, dict)):
            expect = vehicle.get(corner, {}).get(key, vehicle[key])
            assert getattr(params, key) == expect, (corner, key)
    for key, value in vehicle["geometry"].items():
        got = getattr(config.geometry, key)
        assert (list(got) if isinstance(got, tuple) else got) == value, key
    assert config.zenoh.key_prefix == shown["zenoh"]["key_prefix"]


def _subparsers(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return dict(action.choices)
    return {}


def _options(parser: argparse.ArgumentParser) -> list[list[str]]:
    """The option strings of each optional argument of ``parser`` and of its subcommands."""
    found = [[s for s in a.option_strings if s != "-h"] for a in parser._actions
             if a.option_strings and "--help" not in a.option_strings]
    for sub in _subparsers(parser).values():
        found += _options(sub)
    return found


def test_the_readme_commands_table_names_every_command_and_option():
    text = README.read_text(encoding="utf-8")
    commands = _subparsers(build_parser())
    assert len(commands) >= 11
    for name, parser in commands.items():
        rows = " ".join(re.findall(rf"^\| `vdyn {name}[ `].*$", text, flags=re.M))
        assert rows, f'README.md: the commands table has no row for "vdyn {name}"'
        for strings in _options(parser):
            assert any(re.search(rf"(?<![\w-]){re.escape(s)}(?![\w-])", rows) for s in strings), (
                f'README.md: the row of "vdyn {name}" omits its option {"/".join(strings)}')


def test_the_readme_is_an_entry_point():
    lines = README.read_text(encoding="utf-8").count("\n")
    assert lines <= README_MAX_LINES, (
        f"README.md has {lines} lines; keep it <= {README_MAX_LINES} and move the manual to docs/")


# --- links and citations ------------------------------------------------------------------------

LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)\)")


def _prose(text: str) -> str:
    """Markdown without fenced code blocks and inline code (links inside them are not links)."""
    text = re.sub(r"^```.*?^```", "", text, flags=re.S | re.M)
    return re.sub(r"`[^`\n]*`", "", text)


def _anchors(page: Path) -> set[str]:
    """GitHub's heading anchors of a page: lower case, punctuation dropped, spaces to '-'."""
    text = re.sub(r"^```.*?^```", "", page.read_text(encoding="utf-8"), flags=re.S | re.M)
    headings = re.findall(r"^#{1,6} (.+)$", text, flags=re.M)
    return {re.sub(r"[^\w\- ]", "", h.strip().lower()).replace(" ", "-") for h in headings}


def test_every_relative_link_points_into_the_repository():
    broken = []
    for page in PAGES:
        for target in LINK.findall(_prose(page.read_text(encoding="utf-8"))):
            if re.match(r"[a-z][a-z0-9+.-]*:", target):  # https:, mailto:, ...
                continue
            file, _, anchor = target.partition("#")
            dest = (page.parent / file).resolve() if file else page
            where = f"{page.relative_to(ROOT)}: link ({target})"
            if not dest.is_relative_to(ROOT) or not dest.exists():
                broken.append(f"{where}: no such file in the repository")
            elif anchor and dest.suffix == ".md" and anchor not in _anchors(dest):
                broken.append(f"{where}: {dest.relative_to(ROOT)} has no heading #{anchor}")
    assert not broken, "\n".join(broken)


def _repository_files() -> list[str]:
    try:
        out = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard"],
                             cwd=ROOT, capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("not a git checkout")
    return [f for f in out.splitlines() if not f.startswith("tests/data/")]


# documents outside the repository; this file spells their patterns, so it is not scanned
FOREIGN = [re.compile(r"\.\./shared"), re.compile(r"\bBRIEF\b"),
           re.compile(r"\bissues? #?\d+", re.I)]
SELF = Path(__file__).resolve().relative_to(ROOT).as_posix()


def _foreign_citations(path: str, text: str) -> list[str]:
    found = [m.group(0) for rx in FOREIGN for m in rx.finditer(text)]
    for m in re.finditer(r"(docs/)?design\.md", text, flags=re.I):  # the design page is ours
        ours = m.group(0).endswith("design.md") and (m.group(1) or path.startswith("docs/"))
        if not ours:
            found.append(m.group(0))
    return found


def test_no_file_cites_a_document_the_repository_does_not_hold():
    cited = {}
    for name in _repository_files():
        path = ROOT / name
        if name == SELF or not path.is_file():
            continue
        data = path.read_bytes()
        if b"\0" in data:
            continue
        found = _foreign_citations(name, data.decode("utf-8", errors="replace"))
        if found:
            cited[name] = sorted(set(found))
    assert not cited, f"cite documents the repository does not hold: {cited}"


def test_the_citation_check_tells_ours_from_foreign():
    assert _foreign_citations("gateway/codec.py", "see docs/design.md §2") == []
    assert _foreign_citations("docs/bus.md", "[design.md §2](design.md#2)") == []
    assert _foreign_citations("gateway/codec.py", "see DESIGN.md §2") == ["DESIGN.md"]
    assert _foreign_citations("gateway/codec.py", "as design.md says") == ["design.md"]
    assert _foreign_citations("README.md", "in ../shared/x") == ["../shared"]
