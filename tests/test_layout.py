"""Layering: packages talk through public names."""

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("uvms_jax", "sweeps", "tuning", "benchmarks")


def _imports(path):
    tree = ast.parse(path.read_text(), filename=str(path))
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            yield node.lineno, node.module, [a.name for a in node.names]
        elif isinstance(node, ast.Import):
            for a in node.names:
                yield node.lineno, a.name, []


def test_no_private_names_across_packages():
    bad = []
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            for line, module, names in _imports(path):
                top = module.split(".")[0]
                if top not in PACKAGES or top == pkg:
                    continue
                private = [p for p in module.split(".")[1:] if p.startswith("_")] + [n for n in names if n.startswith("_")]
                if private:
                    bad.append(f"{path.relative_to(ROOT)}:{line}: {module} {names}")
    assert not bad, "imports of another package's private names:\n" + "\n".join(bad)


def test_every_imported_module_of_the_project_exists():
    """Imports inside functions run late: a module that was renamed must not linger there."""
    import importlib.util
    import sys

    sys.path.insert(0, str(ROOT))  # benchmarks/ is not installed
    missing = []
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            for line, module, _ in _imports(path):
                if module.split(".")[0] in PACKAGES and importlib.util.find_spec(module) is None:
                    missing.append(f"{path.relative_to(ROOT)}:{line}: {module}")
    assert not missing, "imports of modules that do not exist:\n" + "\n".join(missing)


def test_the_checker_sees_a_private_import(tmp_path):
    p = tmp_path / "x.py"
    p.write_text("from uvms_jax.simulation._hidden import f\nfrom uvms_jax import _scalar\n")
    found = [(m, n) for _, m, n in _imports(p)]
    assert ("uvms_jax.simulation._hidden", ["f"]) in found and ("uvms_jax", ["_scalar"]) in found


def _ruff(*args):
    import shutil
    import subprocess
    import sys

    exe = shutil.which("ruff") or str(Path(sys.executable).with_name("ruff"))
    return subprocess.run([exe, *args, "--no-cache", str(ROOT)], capture_output=True, text=True, cwd=ROOT)


def test_ruff_is_clean():
    """The lint configured in pyproject.toml ([tool.ruff]) passes on the whole tree."""
    out = _ruff("check")
    assert out.returncode == 0, out.stdout + out.stderr


def test_ruff_format_is_clean():
    """Every Python file is as `ruff format` writes it (the line length of [tool.ruff])."""
    out = _ruff("format", "--check")
    assert out.returncode == 0, out.stdout + out.stderr
