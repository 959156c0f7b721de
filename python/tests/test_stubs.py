"""The type stubs (magtrack/__init__.pyi) describe the module: the same public names, the same members of
each class and the same parameter names of each function."""
import ast
import inspect
import pathlib

import magtrack as mt

STUBS = pathlib.Path(mt.__file__).with_name("__init__.pyi")


def stub_tree():
    return ast.parse(STUBS.read_text())


def public(names):
    return {n for n in names if not n.startswith("_")}


def test_stubs_name_every_public_name():
    tree = stub_tree()
    stubbed = set()
    for node in tree.body:
        if isinstance(node, (ast.ClassDef, ast.FunctionDef)):
            stubbed.add(node.name)
        elif isinstance(node, ast.AnnAssign):
            stubbed.add(node.target.id)
    assert public(mt.__all__) <= stubbed, public(mt.__all__) - stubbed
    assert {n for n in stubbed if n not in ("StrPath", "ArrayLike")} <= set(mt.__all__) | {"__version__"}


def test_stub_classes_have_the_module_members():
    for node in stub_tree().body:
        if not isinstance(node, ast.ClassDef) or node.name.endswith("Error"):
            continue
        cls = getattr(mt, node.name)
        stubbed = set()
        for item in node.body:
            if isinstance(item, ast.FunctionDef):
                stubbed.add(item.name)
            elif isinstance(item, ast.AnnAssign):
                stubbed.add(item.target.id)
        real = public(n for n in dir(cls))
        assert real == public(stubbed), (node.name, real ^ public(stubbed))


def test_stub_functions_have_the_module_parameters():
    for node in stub_tree().body:
        if not isinstance(node, ast.FunctionDef):
            continue
        doc = getattr(mt, node.name).__doc__.splitlines()[0]  # pybind11: "name(arg: type = default, ...) -> ret"
        stubbed = [a.arg for a in node.args.args + node.args.kwonlyargs]
        for name in stubbed:
            assert f"{name}:" in doc, (node.name, name, doc)
        assert doc.count(":") - doc.count("::") >= len(stubbed)
