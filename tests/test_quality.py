"""Lint, format, type, dependency and layer checks, run as part of the test suite."""

from __future__ import annotations

import os
import subprocess
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(args, cwd=ROOT, capture_output=True, text=True, check=False)


def test_ruff_lint() -> None:
    res = _run(sys.executable, "-m", "ruff", "check", "src", "tests", "examples")
    assert res.returncode == 0, res.stdout + res.stderr


def test_ruff_format() -> None:
    res = _run(sys.executable, "-m", "ruff", "format", "--check", "src", "tests", "examples")
    assert res.returncode == 0, res.stdout + res.stderr


def test_mypy() -> None:
    res = _run(sys.executable, "-m", "mypy")
    assert res.returncode == 0, res.stdout + res.stderr


def test_deptry_declared_dependencies_match_imports() -> None:
    """Imported but undeclared, declared but unused, transitive only, or a dev extra in src/."""
    res = _run(sys.executable, "-m", "deptry", "--no-ansi", "src")
    assert res.returncode == 0, res.stdout + res.stderr


def test_import_linter_layer_contracts() -> None:
    """The layer rules in pyproject.toml's [tool.importlinter] (see percorr/__init__.py)."""
    config = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
    names = [c["name"] for c in config["tool"]["importlinter"]["contracts"]]
    lint_imports = Path(sys.executable).with_name("lint-imports")
    res = _run(str(lint_imports), "--no-cache")
    assert res.returncode == 0, res.stdout + res.stderr
    for name in names:  # every configured contract was checked and kept
        assert f"{name} KEPT" in res.stdout, res.stdout


def test_the_runtime_loads_numpy_only() -> None:
    """What a user deploys imports no simulator, perception, torch, scipy, pyarrow or plots
    when it runs (the import-linter contract checks the static imports)."""
    code = (
        "import sys; import percorr.runtime; "
        "heavy = ('torch', 'scipy', 'pyarrow', 'matplotlib', 'gymnasium', 'percorr.sim', "
        "'percorr.perception', 'percorr.control', 'percorr.experiment'); "
        "print(','.join(m for m in heavy if m in sys.modules))"
    )
    res = _run(sys.executable, "-c", code)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == "", f"percorr.runtime loaded {res.stdout.strip()}"


def test_contracts_load_lazily_and_old_names_warn() -> None:
    """``percorr.contracts.sets`` loads without torch; every public name resolves; a moved name
    still resolves, with a DeprecationWarning naming its new home."""
    code = (
        "import sys, warnings; import percorr.contracts.sets; "
        "assert 'torch' not in sys.modules and 'pyarrow' not in sys.modules; "
        "import percorr.contracts as c; "
        "[getattr(c, n) for n in c.__all__]; "
        "warnings.simplefilter('error'); "
        "exec('try:\\n    c.RuntimeCorrector\\nexcept DeprecationWarning as e:\\n    print(e)')"
    )
    res = _run(sys.executable, "-c", code)
    assert res.returncode == 0, res.stderr
    assert "percorr.runtime.corrector" in res.stdout, res.stdout


def test_docs_build_strict(tmp_path: Path) -> None:
    """The documentation site (mkdocs.yml, docs/) builds with ``--strict``: every link, anchor
    and API name on its pages resolves, and no docstring the API pages render is malformed."""
    res = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(tmp_path / "site")],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=False,
        env={**os.environ, "NO_MKDOCS_2_WARNING": "1"},
    )
    assert res.returncode == 0, res.stdout + res.stderr
