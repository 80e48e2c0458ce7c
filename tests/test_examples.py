"""What an installed package ships beyond its modules (issue 20): the example files, which were not installed,
so the README's recipes that use them worked only from a clone (``shiftbench examples`` lists and copies
them), and the license pyproject.toml names."""
import pathlib
import re
import subprocess
import sys

from conftest import cli_in_a_fresh_interpreter, installed_copy

from shiftbench.params import read_toml

ROOT = pathlib.Path(__file__).resolve().parents[1]
SHIPPED = sorted(p.name for p in (ROOT / "examples").glob("*.toml"))


def test_an_installed_package_lists_and_copies_every_example(tmp_path):
    site = installed_copy(tmp_path / "site")
    env = {"PYTHONPATH": str(site), "PATH": "/usr/bin:/bin"}

    def shiftbench(*argv):
        return subprocess.run([sys.executable, "-m", "shiftbench.tools.cli", "examples", *argv], cwd=tmp_path,
                              env=env, capture_output=True, text=True, timeout=60)
    listed = shiftbench()
    assert listed.returncode == 0, listed.stderr
    assert [line.split(":")[0] for line in listed.stdout.splitlines() if not line.startswith(" ")][:-1] == SHIPPED
    copied = shiftbench("--all", "--to", "examples")
    assert copied.returncode == 0, copied.stderr
    for name in SHIPPED:
        assert (tmp_path / "examples" / name).read_bytes() == (ROOT / "examples" / name).read_bytes(), name
    assert copied.stdout.count(" copied") == len(SHIPPED)
    # the copies came from the laid-out package, not from this checkout
    where = subprocess.run([sys.executable, "-c", "import shiftbench.examples as e; print(e.__file__)"], cwd=tmp_path,
                           env=env, capture_output=True, text=True, check=True)
    assert where.stdout.startswith(str(site))


def test_copies_never_overwrite_a_changed_file_without_force(tmp_path):
    target = tmp_path / "ex"
    target.mkdir()
    (target / "fill-time.toml").write_text("mine")
    first, again, refused = cli_in_a_fresh_interpreter([["examples", "drift", "--to", str(target)],
                                                        ["examples", "drift.toml", "--to", str(target)],
                                                        ["examples", "--all", "--to", str(target)]])
    assert first[0] == 0 and first[1].strip() == f"examples: {target / 'drift.toml'} copied"
    assert again[0] == 0 and again[1].strip() == f"examples: {target / 'drift.toml'} unchanged"
    # the changed file stops the whole copy: one line, nothing written
    assert refused[0] == 2 and refused[1] == "" and len(refused[2].strip().splitlines()) == 1
    assert "fill-time.toml exists and differs" in refused[2] and "--force" in refused[2]
    assert not (target / "faults-drop5.toml").exists() and (target / "fill-time.toml").read_text() == "mine"
    forced, unknown = cli_in_a_fresh_interpreter([["examples", "--all", "--to", str(target), "--force"],
                                                  ["examples", "no-such", "--to", str(target)]])
    assert forced[0] == 0 and f"{target / 'fill-time.toml'} replaced" in forced[1]
    assert (target / "fill-time.toml").read_bytes() == (ROOT / "examples" / "fill-time.toml").read_bytes()
    assert unknown[0] == 2 and "no example 'no-such': the examples are " + ", ".join(SHIPPED) in unknown[2]


def test_every_readme_recipe_copies_the_examples_it_uses():
    """A code block of the README that names examples/X.toml first copies X with shiftbench examples."""
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    blocks, block = [], None
    for line in text.splitlines():
        if line.startswith("```") and block is None:
            block = []
        elif line.startswith("```"):
            blocks.append(block)
            block = None
        elif block is not None:
            block.append(line)
    used = 0
    for block in blocks:
        copied = set()
        for line in block:
            command = line.split("#", 1)[0]
            for part in command.split("&&"):
                if re.match(r"\s*shiftbench examples ", part):
                    assert "--to examples" in part, part
                    copied |= set(SHIPPED) if "--all" in part else {n if n.endswith(".toml") else f"{n}.toml"
                                                                    for n in part.split()[2:] if not n.startswith("-")
                                                                    and n != "examples"}
                for name in re.findall(r"examples/([\w.-]+\.toml)", part):
                    assert name in SHIPPED and name in copied, (name, line)
                    used += 1
    assert used >= 2


def test_every_docs_page_that_uses_the_examples_says_how_to_copy_them():
    """The documentation's recipes name examples/X.toml too: each such page says how to get them there."""
    pages = [p for p in sorted((ROOT / "docs").glob("*.md")) if re.search(r"examples/[\w.-]+\.toml", p.read_text())]
    assert len(pages) >= 2
    for page in pages:
        text = page.read_text(encoding="utf-8")
        assert "shiftbench examples --all --to examples" in text, page.name
        for name in re.findall(r"examples/([\w.-]+\.toml)", text):
            assert name in SHIPPED, (page.name, name)


def test_the_license_pyproject_names_is_there():
    """pyproject.toml says MIT; the LICENSE file (setuptools puts it in the wheel's metadata) holds it."""
    assert read_toml(ROOT / "pyproject.toml")["project"]["license"] == {"text": "MIT"}
    text = (ROOT / "LICENSE").read_text(encoding="utf-8")
    assert text.startswith("MIT License\n") and "\nCopyright (c) 2026 the shiftbench developers\n" in text
    assert "Permission is hereby granted, free of charge" in text and 'THE SOFTWARE IS PROVIDED "AS IS"' in text
