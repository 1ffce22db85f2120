"""The architecture as a test: one-way layers, no import circle, modules of bounded size.

The layers are written down once, as the import-linter contract in pyproject.toml
([tool.importlinter]). grimp (import-linter's graph) counts every import statement,
function-level ones included, so a circle cannot hide behind a late import.
"""

from __future__ import annotations

from pathlib import Path

import grimp
import pytest
from importlinter.cli import lint_imports

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def graph():
    return grimp.build_graph("jaxik", "reports", include_external_packages=False)


def test_the_layers_contract_is_kept(monkeypatch, capsys):
    monkeypatch.chdir(ROOT)
    assert lint_imports(config_filename=str(ROOT / "pyproject.toml"), no_cache=True) == 0, capsys.readouterr().out


def _cycles(graph) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan, iterative)."""
    index, low, on, stack, out, counter = {}, {}, set(), [], [], [0]
    for root in sorted(graph.modules):
        if root in index:
            continue
        work = [(root, iter(sorted(graph.find_modules_directly_imported_by(root))))]
        index[root] = low[root] = counter[0]
        counter[0] += 1
        stack.append(root)
        on.add(root)
        while work:
            v, it = work[-1]
            for w in it:
                if w not in index:
                    index[w] = low[w] = counter[0]
                    counter[0] += 1
                    stack.append(w)
                    on.add(w)
                    work.append((w, iter(sorted(graph.find_modules_directly_imported_by(w)))))
                    break
                if w in on:
                    low[v] = min(low[v], index[w])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[v])
                if low[v] == index[v]:
                    comp = []
                    while True:
                        w = stack.pop()
                        on.discard(w)
                        comp.append(w)
                        if w == v:
                            break
                    if len(comp) > 1:
                        out.append(sorted(comp))
    return out


def test_no_module_level_import_circle(graph):
    # The contract orders the layers; inside a layer, modules must not import each other
    # in a circle either (the package __init__ files collect their layer and are left out).
    assert _cycles(graph) == []


def test_the_cycle_finder_finds_a_circle():
    class Fake:
        modules = {"a", "b", "c"}

        @staticmethod
        def find_modules_directly_imported_by(m):
            return {"a": {"b"}, "b": {"c"}, "c": {"a"}}[m]

    assert _cycles(Fake()) == [["a", "b", "c"]]


def test_jaxik_never_imports_reports(graph):
    bad = [(m, d) for m in graph.modules if m.split(".")[0] == "jaxik"
           for d in graph.find_modules_directly_imported_by(m) if d.split(".")[0] == "reports"]
    assert bad == []


def test_modules_have_at_most_500_lines_and_the_cli_at_most_100():
    files = [*ROOT.glob("jaxik/**/*.py"), *ROOT.glob("reports/*.py")]
    long = {str(f.relative_to(ROOT)): n for f in files if (n := len(f.read_text().splitlines())) > 500}
    assert long == {}
    assert len((ROOT / "run_sweep.py").read_text().splitlines()) <= 100


def test_the_registry_knows_no_method(graph):
    # It imports only the schema: the methods register themselves (jaxik/methods/__init__.py),
    # and the engine is handed the Method objects.
    assert graph.find_modules_directly_imported_by("jaxik.core._registry") == {"jaxik.core._schema"}
    engine = [m for m in graph.modules if m.startswith("jaxik.engine")]
    assert not any(d.startswith("jaxik.methods") for m in engine for d in graph.find_modules_directly_imported_by(m))
