"""The package's layering, checked on its source (ast): no import cycles, imports only go
downward between layers, no library module imports the CLI, the public API is complete
and importing it stays light."""

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1] / "maglev_ctrl"

#: layer of each top-level piece; a module may import its own layer or a lower one
LAYERS = {"errors": 0, "_version": 0, "files": 0, "render": 0, "data": 0, "physics": 1,
          "solvers": 2, "design": 3, "studies": 4, "cli": 5, "__main__": 6}


def _modules() -> dict[str, Path]:
    out = {}
    for f in ROOT.rglob("*.py"):
        parts = list(f.relative_to(ROOT).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(["maglev_ctrl", *parts])] = f
    return out


def _imports(name: str, path: Path, known: set[str]) -> set[str]:
    """Every maglev_ctrl module ``name`` imports (module level and inside functions)."""
    pkg = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg.split(".")
                base = base[:len(base) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            targets = [mod] + [f"{mod}.{a.name}" for a in node.names]
        else:
            continue
        for t in targets:
            while t and t not in known:
                t = t.rpartition(".")[0]
            if t.startswith("maglev_ctrl") and t != name:
                found.add(t)
    return found


def _layer(module: str) -> int | None:
    parts = module.split(".")
    return None if len(parts) == 1 else LAYERS[parts[1]]


@pytest.fixture(scope="module")
def graph():
    mods = _modules()
    return {m: _imports(m, p, set(mods)) for m, p in mods.items()}


def test_every_module_has_a_layer(graph):
    for m in graph:
        if m != "maglev_ctrl":
            assert m.split(".")[1] in LAYERS, f"{m}: put it in a layer (tests/test_architecture.py)"


def test_imports_only_go_downward_and_never_to_the_cli(graph):
    bad = []
    for m, deps in graph.items():
        lm = _layer(m)
        for d in deps:
            if d == "maglev_ctrl":        # the public API facade: for the CLI and __main__ only
                if lm is not None and lm < LAYERS["cli"]:
                    bad.append(f"{m} imports the package facade maglev_ctrl")
                continue
            ld = _layer(d)
            if lm is not None and ld > lm:
                bad.append(f"{m} (layer {lm}) imports {d} (layer {ld})")
            if d.startswith("maglev_ctrl.cli") and not m.startswith(("maglev_ctrl.cli", "maglev_ctrl.__main__")):
                bad.append(f"{m} imports the CLI ({d})")
    assert not bad, "\n".join(bad)


def test_no_import_cycles(graph):
    state, stack, cycles = {}, [], []

    def visit(m):
        state[m] = 1
        stack.append(m)
        for d in sorted(graph.get(m, ())):
            if state.get(d) == 1:
                cycles.append(" -> ".join(stack[stack.index(d):] + [d]))
            elif d not in state:
                visit(d)
        stack.pop()
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m)
    assert not cycles, "\n".join(cycles)


def test_the_checker_sees_a_violation(tmp_path):
    """The walker resolves relative imports: an upward and a CLI import are found."""
    f = tmp_path / "x.py"
    f.write_text("from ..studies.paper import paper_study\nfrom ..cli import main\n")
    known = {"maglev_ctrl.studies.paper", "maglev_ctrl.cli", "maglev_ctrl.physics.x"}
    assert _imports("maglev_ctrl.physics.x", f, known) == {"maglev_ctrl.studies.paper",
                                                           "maglev_ctrl.cli"}


def test_public_api_names_resolve():
    import maglev_ctrl as mc

    for name in mc.__all__:
        assert getattr(mc, name) is not None, name
    assert {"paper", "load_params", "Parameters", "Model", "simulate", "RunResult", "linearize",
            "tune", "run_sweep", "paper_study", "stability_study", "MaglevError",
            "ParameterError"} <= set(mc.__all__)


def test_importing_the_package_and_the_cli_stays_light():
    """``import maglev_ctrl`` and building the CLI parser load no heavy dependency."""
    code = ("import sys, maglev_ctrl, maglev_ctrl.cli as c; c.build_parser(); "
            "print(' '.join(m for m in ('casadi', 'control', 'scipy', 'matplotlib', 'xarray', "
            "'dask', 'numpy') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "", f"loaded at start: {out.stdout.strip()}"
