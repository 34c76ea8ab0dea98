"""The install lists every package (setuptools warns about, and a wheel drops, an importable
folder that pyproject.toml does not list) and ships the templates and data the code reads."""
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _importable_folders(top: str) -> set[str]:
    out = set()
    for d in [ROOT / top, *(ROOT / top).rglob("*")]:
        rel = d.relative_to(ROOT)
        if d.is_dir() and "__pycache__" not in rel.parts and all(p.isidentifier() for p in rel.parts):
            out.add(".".join(rel.parts))
    return out


def test_every_importable_folder_is_a_listed_package():
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    listed = set(config["packages"])
    found = _importable_folders("codegen") | _importable_folders("firmware_sim")
    assert found - listed == set(), "add these to [tool.setuptools] packages"
    assert listed - found == set(), "listed but not in the tree"
    assert config["package-dir"] == {"": "."}     # the simple layout: a plain .pth editable install


def test_templates_ship_inside_codegen():
    from codegen.render import MANIFEST, templates_dir
    assert (ROOT / "codegen" / "templates").resolve() == (ROOT / "templates").resolve()
    assert templates_dir().resolve() == (ROOT / "templates").resolve()
    for template, _ in MANIFEST:
        assert (ROOT / "codegen" / "templates" / template).is_file(), template
