"""``adapters/can/recordings.py`` and its Vector parsers use python-can through its public API
only (issue 12 part 7): no private attribute of a python-can object (``rd._tail``,
``w._flush()``, ...), no private name imported from ``can``. A minor python-can release may
change its internals; these modules must not notice."""

import ast
import inspect
from pathlib import Path

import can.io.asc
import can.io.blf
import can.io.canutils
import can.io.generic
import can.io.trc
import pytest

import hydrotwin.adapters.can.recordings as recordings
import hydrotwin.adapters.can.vector_asc as vector_asc
import hydrotwin.adapters.can.vector_blf as vector_blf

MODULES = [recordings, vector_asc, vector_blf]


def _tree(mod) -> ast.AST:
    return ast.parse(Path(mod.__file__).read_text(encoding="utf-8"))


def _private(name: str) -> bool:
    return name.startswith("_") and not name.startswith("__")


def _python_can_private_names() -> set[str]:
    """Private attribute names of python-can's file readers and writers (classes and source)."""
    names = set()
    for mod in (can.io.asc, can.io.blf, can.io.canutils, can.io.generic, can.io.trc):
        for obj in vars(mod).values():
            if inspect.isclass(obj):
                names |= {a for a in dir(obj) if _private(a)}
        names |= {n.attr for n in ast.walk(ast.parse(inspect.getsource(mod)))
                  if isinstance(n, ast.Attribute) and _private(n.attr)}
    return names


def _own_names(trees) -> set[str]:
    """Private names our modules define: methods, and attributes set on ``self``."""
    own = set()
    for t in trees:
        for n in ast.walk(t):
            if isinstance(n, (ast.FunctionDef, ast.ClassDef)) and _private(n.name):
                own.add(n.name)
            if isinstance(n, ast.Attribute) and isinstance(n.value, ast.Name) and n.value.id == "self" \
                    and isinstance(n.ctx, ast.Store):
                own.add(n.attr)
            if isinstance(n, ast.Assign):
                own |= {t.id for t in n.targets if isinstance(t, ast.Name) and _private(t.id)}
    return own


def test_python_can_private_names_are_known():
    """The check below knows python-can's internals that recordings.py once used."""
    names = _python_can_private_names()
    assert {"_buffer_size", "_flush", "_tail", "_parse_container", "_datetime_to_timestamp",
            "_process_fd_can_frame", "_process_classic_can_frame"} <= names


@pytest.mark.parametrize("mod", MODULES, ids=lambda m: m.__name__.rsplit(".", 1)[1])
def test_no_private_attribute_of_python_can_objects(mod):
    """Every ``x._name`` outside ``self`` names something our own modules define, and nothing
    python-can's readers and writers have."""
    trees = [_tree(m) for m in MODULES]
    own = _own_names(trees)
    theirs = _python_can_private_names()
    bad = []
    for n in ast.walk(_tree(mod)):
        if isinstance(n, ast.Attribute) and _private(n.attr):
            if isinstance(n.value, ast.Name) and n.value.id in ("self", "cls"):
                continue
            if n.attr not in own or n.attr in theirs:
                bad.append(f"line {n.lineno}: .{n.attr}")
    assert bad == []


@pytest.mark.parametrize("mod", MODULES, ids=lambda m: m.__name__.rsplit(".", 1)[1])
def test_no_private_python_can_import(mod):
    for n in ast.walk(_tree(mod)):
        if isinstance(n, ast.ImportFrom) and (n.module or "").split(".")[0] == "can":
            assert not [a.name for a in n.names if a.name.startswith("_")], n.lineno
            assert not (n.module or "").split(".")[-1].startswith("_"), n.module


def test_python_can_readers_of_vector_formats_not_used():
    """ASC and BLF are parsed, and BLF written, by our modules: recordings.py imports none of
    python-can's ASCReader, BLFReader, BLFWriter (whose internals it used)."""
    text = Path(recordings.__file__).read_text(encoding="utf-8")
    for name in ("ASCReader", "BLFReader", "BLFWriter"):
        assert name not in text
    assert "rd._" not in text and "w._" not in text
