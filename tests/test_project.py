"""Checks that keep the project's docs, CI and code style from drifting."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner
from laptraj_cli.main import COMMANDS, cli

ROOT = Path(__file__).resolve().parent.parent
README = (ROOT / "README.md").read_text()


def test_readme_starts_with_the_two_commands_and_ci_runs_the_second():
    blocks = re.findall(r"```bash\n(.*?)\n```", README, flags=re.S)
    assert len(blocks) >= 2
    setup_and_run, setup_and_test = blocks[0].strip(), blocks[1].strip()
    assert "pip install ." in setup_and_run and "laptraj edit samples/" in setup_and_run
    assert 'pip install -e ".[test]"' in setup_and_test and "pytest" in setup_and_test
    assert setup_and_test in (ROOT / ".ci" / "run").read_text()


def test_the_readme_sample_exists():
    for path in re.findall(r"samples/[\w./-]+", README.split("```")[1]):
        assert (ROOT / path).is_file(), path


@pytest.mark.parametrize("name", sorted(COMMANDS))
def test_every_command_has_help_and_is_in_the_readme(name):
    result = CliRunner().invoke(cli, [name, "--help"])
    assert result.exit_code == 0
    assert len(result.stdout.splitlines()) > 5
    assert f"laptraj {name}" in README


def test_ruff_is_clean():
    ruff = shutil.which("ruff") or str(Path(sys.executable).with_name("ruff"))
    if not Path(ruff).exists():
        pytest.fail("ruff is a test dependency; install the 'test' extra")
    result = subprocess.run([ruff, "check", "--output-format", "concise", str(ROOT)],
                            capture_output=True, text=True)
    assert result.returncode == 0, result.stdout + result.stderr


def test_the_readme_library_example_runs(monkeypatch):
    code = re.search(r"## Library\n\n```python\n(.*?)```", README, flags=re.S).group(1)
    monkeypatch.chdir(ROOT)
    namespace: dict = {}
    exec(compile(code, "README.md", "exec"), namespace)  # noqa: S102 - our own README
    assert namespace["result"].points.shape == (1000, 2)
    assert [r.stage for r in namespace["result"].reports] == ["align", "laplace", "arap"]
    assert namespace["timed"].duration == pytest.approx(3.0)


def test_tests_import_the_working_tree():
    import laptraj_cli

    import laptraj

    assert Path(laptraj.__file__).resolve() == ROOT / "laptraj" / "__init__.py"
    assert Path(laptraj_cli.__file__).resolve() == ROOT / "cli" / "__init__.py", (
        "laptraj_cli is not the working tree's cli/: install with pip install -e \".[test]\"")


def test_importing_laptraj_loads_no_command_line_code():
    code = "import sys, laptraj; print(sorted(m for m in sys.modules if m.split('.')[0] in " \
           "('click', 'laptraj_cli', 'matplotlib', 'toppra', 'distributed')))"
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                            cwd=ROOT, check=True)
    assert result.stdout.strip() == "[]"


def _packages(folder: Path, *tops: str) -> set[str]:
    """Dotted names of the packages under ``folder/top`` for each top (never a venv
    or anything else that happens to lie in the checkout)."""
    return {str(p.parent.relative_to(folder)).replace("/", ".")
            for top in tops for p in (folder / top).rglob("__init__.py")
            if "__pycache__" not in p.parts}


def test_the_wheel_holds_every_package(tmp_path):
    import zipfile

    source = tmp_path / "source"
    for name in ("laptraj", "cli"):
        shutil.copytree(ROOT / name, source / name,
                        ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    for name in ("pyproject.toml", "setup.py", "README.md"):
        shutil.copy(ROOT / name, source / name)
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation",
                    "--no-index", "-q", "-w", str(tmp_path / "dist"), str(source)],
                   check=True, capture_output=True, text=True)
    (wheel,) = (tmp_path / "dist").glob("laptraj-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    held = {name.rsplit("/", 1)[0].replace("/", ".") for name in names
            if name.endswith("/__init__.py")}
    expected = _packages(ROOT, "laptraj", "cli")
    expected = {"laptraj_cli" + name[3:] if name.startswith("cli") else name for name in expected}
    assert held == expected
    assert "laptraj/py.typed" in names


def test_mypy_is_clean():
    result = subprocess.run([sys.executable, "-m", "mypy", "--no-error-summary"],
                            capture_output=True, text=True, cwd=ROOT)
    assert result.returncode == 0, result.stdout + result.stderr


def test_how_it_works_names_modules_that_exist_and_every_package():
    section = README.split("## How it works\n", 1)[1].split("\n## ", 1)[0]
    named = set(re.findall(r"`(laptraj/[\w/]+(?:\.py)?/?)`", section))
    assert named, "the section names the modules that hold each stage"
    for path in named:
        assert (ROOT / path).exists(), path
    # Files named inside a package's bullet (`lm.py`) exist in some package of laptraj/.
    files = {p.name for p in (ROOT / "laptraj").rglob("*.py")}
    for name in re.findall(r"`(\w+\.py)`", section):
        assert name in files, name
    packages = {p.parent.relative_to(ROOT).as_posix() + "/"
                for p in (ROOT / "laptraj").glob("*/__init__.py")}
    missing = {p for p in packages if not any(n.startswith(p) for n in named)}
    assert not missing, f"packages the section does not mention: {sorted(missing)}"


def test_the_readme_cli_reference_is_the_current_help():
    from tests import cli_reference

    section = cli_reference.current(README)
    assert section is not None, f"README.md has no {cli_reference.START!r} section"
    assert section == cli_reference.render(), (
        f"README.md's command-line reference differs from --help; run: {cli_reference.UPDATE}")
