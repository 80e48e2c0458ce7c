"""The layout rules: what imports what, and what the command line loads before it runs a command."""
import ast
import pathlib
import subprocess
import sys

import pytest

from shiftbench.tools.cli import COMMANDS

ROOT = pathlib.Path(__file__).resolve().parents[1]
#: package folder -> import name (pyproject.toml's package-dir)
PACKAGES = {"core": "shiftbench", "dbc": "shiftbench.dbc", "plant": "shiftbench.plant", "tcu": "shiftbench.tcu",
            "tools": "shiftbench.tools", "tools/subcommands": "shiftbench.tools.subcommands",
            **{f"tools/{group}": f"shiftbench.tools.{group}" for group in ("running", "logs", "thesis", "faults")},
            "examples": "shiftbench.examples"}
#: the library of tools/, grouped by what a newcomer looks for; tools/ itself holds only the command line
TOOL_GROUPS = ("tools/running", "tools/logs", "tools/thesis", "tools/faults")
HEAVY = ("can", "cantools", "numba", "matplotlib")
# the plant kernel and what steps it may compile numba; the nodes are the CAN adapters
KERNEL_OR_NODE = {"plant/model.py", "plant/powertrain.py", "plant/reference.py", "plant/openloop.py",
                  "plant/node.py", "plant/ecm_node.py", "tcu/node.py", "tcu/uds.py"}


def _modules(folder):
    return sorted(p for p in (ROOT / folder).glob("*.py") if p.name != "__init__.py")


def _imports(path):
    """(module, level, names) of every import statement in a file."""
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            yield node.module or "", node.level, [a.name for a in node.names]
        elif isinstance(node, ast.Import):
            for a in node.names:
                yield a.name, 0, []


def _loaded_after(statements):
    """Run ``statements`` (one per line) in a fresh interpreter; the heavy modules loaded after each."""
    code = "import sys\n" + "\n".join(
        f"{s}\nprint({s!r}, sorted(m for m in {HEAVY!r} if m in sys.modules))" for s in statements)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT).stdout
    return [line for line in out.splitlines()]


def test_bus_free_algorithms_import_no_bus_code_and_no_compiler():
    """plant/ and tcu/ modules (but the kernel and the node adapters) load neither python-can, cantools nor numba."""
    names = [f"import {PACKAGES[folder]}.{p.stem}" for folder in ("plant", "tcu") for p in _modules(folder)
             if f"{folder}/{p.name}" not in KERNEL_OR_NODE]
    assert len(names) >= 10
    for line in _loaded_after(names):
        assert line.endswith("[]"), line


def test_version_and_help_load_nothing_heavy():
    """The start-up that makes `shiftbench --version` as fast as `cantools --version` (benchmarks/bench_startup.py)."""
    runs = [f"from shiftbench.tools.cli import main\ntry:\n    main([{flag!r}])\nexcept SystemExit:\n    pass"
            for flag in ("--version", "--help")]
    for run in runs:
        code = f"import sys\n{run}\nprint(sorted(m for m in {HEAVY + ('numpy', 'shiftbench.plant')!r} if m in sys.modules))"
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT)
        assert out.stdout.strip().splitlines()[-1] == "[]", out.stdout


@pytest.mark.parametrize("folder", ["plant", "tcu"])
def test_plant_and_tcu_never_import_each_other(folder):
    other = {"plant": "tcu", "tcu": "plant"}[folder]
    for path in _modules(folder):
        for module, level, names in _imports(path):
            assert not (level == 2 and (module == other or module.startswith(other + "."))), path
            assert not module.startswith(f"shiftbench.{other}"), path


def test_no_library_module_imports_a_subcommand_or_exits():
    """Only tools/cli.py turns errors into exit codes; library code raises (shiftbench.errors)."""
    library = [p for folder in ("core", "dbc", "plant", "tcu", "tools", *TOOL_GROUPS) for p in _modules(folder)
               if p != ROOT / "tools" / "cli.py"]
    assert len(library) >= 58
    for path in library:
        for module, level, names in _imports(path):
            assert "subcommands" not in module and "subcommands" not in names, path
        text = path.read_text()
        assert "sys.exit(" not in text and "SystemExit" not in text, path


def test_every_subcommand_module_is_listed_and_thin():
    modules = {p.stem for p in _modules("tools/subcommands")}
    assert modules == {module for module, _ in COMMANDS.values()}
    for name, (module, help_text) in COMMANDS.items():
        tree = ast.parse((ROOT / "tools" / "subcommands" / f"{module}.py").read_text())
        functions = {n.name for n in tree.body if isinstance(n, ast.FunctionDef)}
        assert {"add_arguments", "run"} <= functions, name
        assert ast.get_docstring(tree).startswith(f"shiftbench {name}: "), name
        assert help_text


def test_tools_library_lives_in_its_groups():
    """tools/ holds the command line and the docs generator; the library is in its sub-packages, each installed."""
    assert {p.name for p in _modules("tools")} == {"cli.py", "docgen.py"}
    pyproject = (ROOT / "pyproject.toml").read_text()
    for folder, name in PACKAGES.items():
        assert (ROOT / folder / "__init__.py").exists(), folder
        assert f'"{name}"' in pyproject, name
    for group in TOOL_GROUPS:
        assert len(_modules(group)) >= 2, group
