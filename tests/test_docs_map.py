"""docs/cli.md's "Where things are" holds every module of engine/ as the tree is now: one row per package
(``engine/PKG/``, each module named ``NAME.py`` in backticks), one row per top-level module (``engine/NAME.py``)."""
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "cli.md"
ENGINE = ROOT / "engine"


def map_rows(text: str) -> dict[str, str]:
    """The table of the section: {first cell's path: the rest of the row}."""
    section = re.search(r"^## Where things are\n(.*?)(?=^## |\Z)", text, re.M | re.S)
    assert section, "docs/cli.md has no '## Where things are' section"
    rows = {}
    for line in section.group(1).splitlines():
        cells = [cell.strip() for cell in line.strip().strip("|").split("|")]
        if not line.startswith("|") or len(cells) < 2 or set(cells[0]) <= set("- "):
            continue
        path = re.fullmatch(r"`([^`]+)`", cells[0])
        if path:
            rows[path.group(1)] = "|".join(cells[1:])
    return rows


def engine_tree() -> tuple[set[str], dict[str, set[str]]]:
    """Top-level modules (``engine/NAME.py``) and packages (``engine/PKG/`` -> its modules' file names)."""
    top = {f"engine/{p.name}" for p in ENGINE.glob("*.py") if p.name != "__init__.py"}
    packages = {}
    for folder in {module.parent for module in ENGINE.rglob("*.py")}:  # with an __init__.py or not
        if folder == ENGINE or "__pycache__" in folder.parts:
            continue
        key = folder.relative_to(ROOT).as_posix() + "/"
        packages[key] = {p.name for p in folder.glob("*.py") if p.name != "__init__.py"}
    return top, packages


def map_problems(rows: dict[str, str], top: set[str], packages: dict[str, set[str]]) -> list[str]:
    problems = []
    for path in sorted(top):
        if path not in rows:
            problems.append(f"{path}: no row")
    for package, modules in sorted(packages.items()):
        if package not in rows:
            problems.append(f"{package}: no row (its modules: {', '.join(sorted(modules))})")
            continue
        named = set(re.findall(r"`(\w+\.py)`", rows[package]))
        problems += [f"{package}{name}: not named in its row" for name in sorted(modules - named)]
        problems += [f"{package}{name}: named in the map, not in the tree" for name in sorted(named - modules)]
    for path in sorted(rows):
        if path.startswith("engine/") and path not in top and path not in packages:
            problems.append(f"{path}: a row of the map, not in the tree")
        elif not path.startswith("engine/") and not (ROOT / path).exists():
            problems.append(f"{path}: a row of the map, not in the repository")
    return problems


def test_the_map_names_every_module_of_the_engine_and_no_other():
    rows = map_rows(DOC.read_text(encoding="utf-8"))
    top, packages = engine_tree()
    assert "engine/pipeline.py" in top and "engine/heights/" in packages  # the tree is read, not empty
    problems = map_problems(rows, top, packages)
    assert not problems, "docs/cli.md, 'Where things are', against engine/:\n" + "\n".join(problems)


def test_the_check_finds_a_missing_module_and_a_stale_one():
    """The same check on a table that lacks a module and names one the tree has not."""
    text = (
        "## Where things are\n\n| path | what is in it |\n| --- | --- |\n"
        "| `engine/pipeline.py` | the pipeline |\n"
        "| `engine/gone.py` | removed |\n"
        "| `engine/heights/` | `rule.py` (the rule), `shadows.py`, `old.py` |\n\n## Next\n"
        "| `engine/later.py` | not in the section |\n"
    )
    rows = map_rows(text)
    assert set(rows) == {"engine/pipeline.py", "engine/gone.py", "engine/heights/"}
    problems = map_problems(rows, {"engine/pipeline.py", "engine/batch.py"},
                            {"engine/heights/": {"rule.py", "shadows.py", "sun.py"}})
    assert problems == [
        "engine/batch.py: no row",
        "engine/heights/sun.py: not named in its row",
        "engine/heights/old.py: named in the map, not in the tree",
        "engine/gone.py: a row of the map, not in the tree",
    ]
