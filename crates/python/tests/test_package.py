"""The package: its names, its type stubs (complete and in step with the
native module), and bad input for the flags."""

import ast
import inspect
from pathlib import Path

import pytest

import aif_attention as aif
from aif_attention import _native
from conftest import EIGHTH

STUB = Path(aif.__file__).with_name("__init__.pyi")


def stub_names():
    """{class name: its method and property names}, and the module's other names."""
    tree = ast.parse(STUB.read_text())
    classes, names = {}, set()
    for node in tree.body:
        if isinstance(node, ast.ClassDef):
            classes[node.name] = {n.name for n in node.body if isinstance(n, ast.FunctionDef)}
        elif isinstance(node, ast.FunctionDef):
            names.add(node.name)
        elif isinstance(node, ast.AnnAssign):
            names.add(node.target.id)
        elif isinstance(node, ast.Assign):
            names.update(t.id for t in node.targets)
    return classes, names


def test_the_package_exports_what_it_names():
    assert aif.__version__ not in ("", "unknown")
    for name in aif.__all__:
        assert hasattr(aif, name), name
    assert aif.CONDITIONS == ("endo-valid", "endo-invalid", "exo-valid", "exo-invalid")
    assert aif.REACH == ("reach-bottom-up", "reach-top-down")
    assert aif.MODES == ("none", "bottom-up", "top-down")
    assert aif.WEIGHTS_DIR_VAR == "AIF_ATTENTION_WEIGHTS_DIR" and aif.MAX_BATCH == 65536


def test_the_stubs_cover_the_native_module_and_only_it():
    classes, names = stub_names()
    public = {n for n in dir(_native) if not n.startswith("_")}
    native_classes = {n for n in public if inspect.isclass(getattr(_native, n))}
    assert set(classes) == native_classes
    assert public - native_classes <= names
    assert set(aif.__all__) - native_classes <= names
    for cls in native_classes:
        members = {n for n in dir(getattr(_native, cls)) if not n.startswith("_")}
        assert members == {n for n in classes[cls] if not n.startswith("_")}, cls


def test_the_docstrings_are_there():
    for obj in [aif.Config, aif.Agent, aif.SimulatedWorld, aif.run_trials, aif.plan_trials, aif.reproduce, aif.default_weights]:
        assert obj.__doc__ and len(obj.__doc__) > 30, obj
    for cls in [aif.Config, aif.Agent, aif.SimulatedWorld]:
        for name in dir(cls):
            if not name.startswith("_"):
                assert getattr(cls, name).__doc__, f"{cls.__name__}.{name}"
    assert "image, cue, camera" in aif.Agent.step.__text_signature__


def test_flags_and_strings_are_type_checked(tmp_path):
    with pytest.raises(TypeError):
        aif.Agent(weights=EIGHTH, fast="yes")
    with pytest.raises(TypeError):
        aif.Agent(weights=EIGHTH, task=1)
    with pytest.raises(TypeError):
        aif.default_weights(fast=1)
    with pytest.raises(TypeError):
        aif.Config.from_toml_str(3)
    with pytest.raises(TypeError):
        aif.run_trials("exo-valid", n=1, fast=True, progress="no")
    with pytest.raises(TypeError):
        aif.reproduce(out=3, fast=True)
    with pytest.raises(TypeError):
        aif.reproduce(out=tmp_path / "x", fast=True, force="yes")
    with pytest.raises(ValueError, match="condition"):
        aif.plan_trials("sideways")
    with pytest.raises(TypeError, match="config"):
        aif.plan_trials(config=[])
