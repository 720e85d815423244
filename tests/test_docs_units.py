"""docs/units.md and docs/new_unit.md cannot go stale.

The catalogue must have a section for every node class that ``coagents``
exports, list every constructor argument with the default the code has, and
say for each node what it reads, emits, learns from and does in greedy mode.
The guide's code excerpts must be the example's code.
"""

from __future__ import annotations

import inspect
import re
from pathlib import Path

import pytest
import torch

import coagents
from coagents.node import Node

ROOT = Path(__file__).resolve().parents[1]
CATALOGUE = ROOT / "docs" / "units.md"
GUIDE = ROOT / "docs" / "new_unit.md"
FIELDS = ("**Inputs**", "**Output**", "**Learning signal**", "**Greedy mode**")


def exported_nodes() -> dict[str, type]:
    out = {}
    for name in coagents.__all__:
        value = getattr(coagents, name)
        if isinstance(value, type) and issubclass(value, Node):
            out[name] = value
    return out


def sections() -> dict[str, str]:
    """``{class name: section text}`` for the ``## `Name`...`` headings."""
    out, name, lines = {}, None, []
    for line in CATALOGUE.read_text().splitlines():
        if line.startswith("## "):
            if name:
                out[name] = "\n".join(lines)
            found = re.match(r"## `(\w+)`", line)
            name, lines = (found.group(1) if found else None), []
        elif name:
            lines.append(line)
    if name:
        out[name] = "\n".join(lines)
    return out


def documented_arguments(section: str) -> dict[str, str]:
    """``{argument: default cell}`` from a section's ``| argument | default | meaning |`` table."""
    rows = {}
    for line in section.splitlines():
        cells = [c.strip() for c in re.split(r"(?<!\\)\|", line)[1:-1]]
        if len(cells) == 3 and re.fullmatch(r"`\w+`", cells[0]):
            rows[cells[0].strip("`")] = cells[1]
    return rows


def default_cell(parameter: inspect.Parameter) -> str:
    """How the catalogue writes a default: ``required`` or the value in code form."""
    value = parameter.default
    if value is inspect.Parameter.empty:
        return "required"
    if isinstance(value, str):
        return f'`"{value}"`'
    if isinstance(value, torch.dtype):
        return f"`{value}`"  # torch.float32
    return f"`{value!r}`"


def test_every_exported_node_class_has_a_section():
    missing = sorted(set(exported_nodes()) - set(sections()))
    assert not missing, f"docs/units.md has no section for {missing}"
    for name, cls in exported_nodes().items():
        section = sections()[name]
        if cls is not Node:
            absent = [f for f in FIELDS if f not in section]
            assert not absent, f"docs/units.md, {name}: no {absent}"


@pytest.mark.parametrize("name", sorted(exported_nodes()))
def test_every_constructor_argument_is_documented_with_its_default(name):
    cls = exported_nodes()[name]
    parameters = list(inspect.signature(cls.__init__).parameters.values())[1:]
    documented = documented_arguments(sections()[name])
    code = {p.name: default_cell(p) for p in parameters}
    assert sorted(documented) == sorted(code), (
        f"docs/units.md, {name}: documents {sorted(documented)}, the constructor takes "
        f"{sorted(code)}"
    )
    for argument, cell in code.items():
        assert documented[argument] == cell, (
            f"docs/units.md, {name}.{argument}: the table says {documented[argument]}, "
            f"the code's default is {cell}"
        )


def test_the_guides_excerpts_are_the_examples_code():
    """Each block after ``<!-- excerpt: PATH -->`` is PATH's code, line for line in order."""
    text = GUIDE.read_text()
    blocks = re.findall(r"<!-- excerpt: (\S+) -->\n```python\n(.*?)```", text, re.S)
    assert len(blocks) >= 5
    for path, block in blocks:
        source = [line.rstrip() for line in (ROOT / path).read_text().splitlines()]
        position = 0
        for line in block.rstrip("\n").splitlines():
            if line.strip() in ("", "..."):
                continue
            try:
                position = source.index(line.rstrip(), position) + 1
            except ValueError:
                raise AssertionError(
                    f"docs/new_unit.md: {line.strip()!r} is not in {path} (after line {position})"
                ) from None


def test_the_docs_link_each_other_and_name_real_files():
    for doc in (CATALOGUE, GUIDE):
        for target in re.findall(r"\]\(([^)#:]+)\)", doc.read_text()):
            assert (doc.parent / target).exists(), f"{doc.name}: broken link {target}"
        for path in re.findall(
            r"`((?:coagents|tests|examples|docs)/[\w/.]+\.(?:py|md|c))`", doc.read_text()
        ):
            assert (ROOT / path).exists(), f"{doc.name}: names {path}, which does not exist"
