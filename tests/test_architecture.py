"""The code's shape: every stage's DVC deps cover the modules it runs and the files it reads; no import cycles."""

import ast
import re
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = {"stbeamsnet": ROOT / "src", "pipeline": ROOT}
# Settings a stage script uses in a Hydra sweep only: pipeline.train then evaluates the sweep job's folds into
# the job's own folder, comparing data.raw_dir with paths.simulated (under DVC, the evaluate stage does that).
SWEEP_ONLY = {
    "pipeline.train": {"paths.metrics", "paths.horizon_metrics", "paths.predictions", "data.raw_dir", "paths.simulated"}
}


def module_file(name: str) -> Path | None:
    """Return the file of a project module (a package's __init__.py), None for a module from elsewhere."""
    top = name.split(".")[0]
    if top not in PACKAGES:
        return None
    base = PACKAGES[top].joinpath(*name.split("."))
    for path in (base.with_suffix(".py"), base / "__init__.py"):
        if path.exists():
            return path
    return None


def imports(path: Path) -> set[str]:
    """Return the project modules a file imports anywhere in it (function bodies included), with their packages."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
            names |= {f"{node.module}.{a.name}" for a in node.names}  # `from package import module`
    out = set()
    for name in names:
        parts = name.split(".")
        out |= {".".join(parts[:i]) for i in range(1, len(parts) + 1)}  # importing a.b.c runs a and a.b too
    return {n for n in out if module_file(n) is not None}


def closure(entry: str) -> dict[str, Path]:
    """Return every project module that running `python -m entry` imports, by name."""
    seen, todo = {}, [entry, *[".".join(entry.split(".")[:i]) for i in range(1, entry.count(".") + 1)]]
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        seen[name] = module_file(name)
        todo += sorted(imports(seen[name]) - set(seen))
    return seen


def stages() -> dict[str, dict]:
    """Return dvc.yaml's stages, a foreach/matrix stage by its template."""
    return {
        name: stage.get("do", stage)
        for name, stage in yaml.safe_load((ROOT / "dvc.yaml").read_text())["stages"].items()
    }


def resolve(value: str, params: dict) -> str:
    """Return a dvc.yaml string with its ${a.b} references filled in from params.yaml (${item} stays)."""

    def lookup(m):
        node = params
        for key in m.group(1).split("."):
            if not isinstance(node, dict) or key not in node:
                return m.group(0)
            node = node[key]
        return str(node)

    return re.sub(r"\$\{([\w.]+)\}", lookup, value)


def paths_of(entries, params: dict) -> list[str]:
    """Return the paths of a deps or outs list (an entry may be a mapping of one path to its options)."""
    return [resolve(next(iter(e)) if isinstance(e, dict) else e, params) for e in entries or []]


def covered(path: str, deps: list[str]) -> bool:
    """Return True when `path` is one of `deps` or lies under one (a param key under a param section alike)."""
    return any(path == d or path.startswith(d.rstrip("/") + "/") or path.startswith(d + ".") for d in deps)


def read_settings(entry: Path) -> set[str]:
    """Return the path settings a stage script passes on: cfg.paths.<x>, cfg.data.raw_dir, cfg.calibrate.out_*."""
    found = set()
    for node in ast.walk(ast.parse(entry.read_text())):
        if (
            isinstance(node, ast.Attribute)
            and isinstance(node.value, ast.Attribute)
            and isinstance(node.value.value, ast.Name)
            and node.value.value.id == "cfg"
        ):
            section = node.value.attr
            if section == "paths" or (section, node.attr) in (("data", "raw_dir"), ("calibrate", "out_json")):
                found.add(f"{section}.{node.attr}")
    return found


def missing_deps(root_stages: dict[str, dict], params: dict) -> list[str]:
    """Return 'stage: file' for every module a stage imports and every file setting it uses that its deps miss."""
    problems = []
    for name, stage in root_stages.items():
        entry = re.search(r"python -m ([\w.]+)", stage["cmd"]).group(1)
        deps = paths_of(stage.get("deps"), params)
        outs = (
            paths_of(stage.get("outs"), params)
            + paths_of(stage.get("metrics"), params)
            + paths_of(stage.get("plots"), params)
        )
        for path in closure(entry).values():
            rel = path.relative_to(ROOT).as_posix()
            if not covered(rel, deps):
                problems.append(f"{name}: {rel}")
        tracked = stage.get("params") or []
        for setting in sorted(read_settings(module_file(entry)) - SWEEP_ONLY.get(entry, set())):
            value = resolve("${" + setting + "}", params)
            # Covered: a file it reads (a dep), a folder it writes (an out, or a dep's folder), or a value it
            # only compares (a param).
            if any(covered(value, [p]) or covered(p, [value]) for p in deps + outs) or covered(setting, tracked):
                continue
            problems.append(f"{name}: {value} ({setting})")
    return problems


def test_every_stage_depends_on_the_code_it_runs_and_the_files_it_reads():
    params = yaml.safe_load((ROOT / "params.yaml").read_text())
    assert missing_deps(stages(), params) == []


def test_the_check_names_a_module_a_stage_imports_but_does_not_list():
    params = yaml.safe_load((ROOT / "params.yaml").read_text())
    trimmed = {"evaluate": {**stages()["evaluate"]}}
    trimmed["evaluate"]["deps"] = [d for d in trimmed["evaluate"]["deps"] if "evaluation" not in d]
    problems = missing_deps(trimmed, params)
    assert "evaluate: src/stbeamsnet/evaluation/evaluate.py" in problems
    no_input = {"report": {**stages()["report"]}}
    no_input["report"]["deps"] = [d for d in no_input["report"]["deps"] if "calibration" not in resolve(d, params)]
    assert f"report: {params['calibrate']['out_json']} (calibrate.out_json)" in missing_deps(no_input, params)


def test_no_module_imports_a_module_that_imports_it_back():
    modules = {
        ".".join(p.relative_to(ROOT / "src").with_suffix("").parts).removesuffix(".__init__"): p
        for p in (ROOT / "src" / "stbeamsnet").rglob("*.py")
    }
    # Packages' __init__ files hold docstrings only, so the edges are module to module.
    graph = {
        m: {i for i in imports(p) if i in modules and modules[i].name != "__init__.py" and i != m}
        for m, p in modules.items()
    }
    for start in graph:
        todo, seen = list(graph[start]), set()
        while todo:
            m = todo.pop()
            assert m != start, f"import cycle through {start}"
            if m not in seen:
                seen.add(m)
                todo += graph[m]


@pytest.mark.parametrize("path", sorted((ROOT / "src" / "stbeamsnet").rglob("*.py")), ids=lambda p: p.name)
def test_no_module_is_longer_than_about_400_lines(path):
    assert len(path.read_text().splitlines()) <= 440, f"{path.relative_to(ROOT)}: split it"
