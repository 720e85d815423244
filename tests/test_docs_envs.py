"""docs/envs.md's constructor signatures are the constructors' own.

The page gives each room class's signature as a code block
(``LidarRoomEnv(*, modified=False, ...)``); read as a ``def`` line, its
parameters, their kinds and their defaults must be those of the class, so an
argument added to the code (``BatchedLidarRoom(backend=)``) cannot go missing
from the page.
"""

from __future__ import annotations

import ast
import inspect
import re

import pytest
from gymnasium.vector import AutoresetMode

from envs.batched_room import BatchedLidarRoom
from envs.lidar_room import LidarRoomEnv
from tests.helpers import ROOT

DOC = (ROOT / "docs" / "envs.md").read_text()


def documented(name: str) -> list[tuple]:
    """``(name, kind, default)`` of each parameter of ``name``'s signature block."""
    (block,) = re.findall(r"```python\n(" + name + r"\(.*?\))\n```", DOC, re.S)
    tree = ast.parse("def " + block + ": pass")
    args = tree.body[0].args
    positional = [a.arg for a in args.args]
    pos_defaults = [None] * (len(positional) - len(args.defaults)) + args.defaults

    def value(node):  # (a default of the page, as the class would have it)
        if node is None:
            return inspect.Parameter.empty
        return eval(ast.unparse(node), {"AutoresetMode": AutoresetMode})

    out = [
        (a, inspect.Parameter.POSITIONAL_OR_KEYWORD, value(d))
        for a, d in zip(positional, pos_defaults, strict=True)
    ]
    out += [
        (a.arg, inspect.Parameter.KEYWORD_ONLY, value(d))
        for a, d in zip(args.kwonlyargs, args.kw_defaults, strict=True)
    ]
    return out


@pytest.mark.parametrize("cls", [LidarRoomEnv, BatchedLidarRoom], ids=lambda c: c.__name__)
def test_the_signature_on_the_page_is_the_constructors(cls):
    params = list(inspect.signature(cls.__init__).parameters.values())[1:]  # (no self)
    actual = [(p.name, p.kind, p.default) for p in params]
    assert documented(cls.__name__) == actual
