"""Parts straight from CAD: `object: {units, up, rest}` place a mesh written in any unit and
orientation exactly where the same part in metres, z up, would be."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from actsense.engine.build.loader import check_file, load_task
from actsense.engine.run.compose import make_run
from actsense.primitives.object_model import UNITS, UP, ObjectModel
from conftest import MESHES, TASKS


@pytest.fixture(scope="module")
def metres():
    return trimesh.load(MESHES / "v_block.stl", force="mesh")


def write_as(mesh: trimesh.Trimesh, folder, units: str, up: str):
    """The part as a CAD export would write it: in ``units``, with ``up`` as its up axis."""
    m = mesh.copy()
    tf = np.eye(4)
    tf[:3, :3] = UP[up].T / UNITS[units]  # the inverse of what the loader applies
    m.apply_transform(tf)
    path = folder / f"part_{units}_{up}.stl"
    m.export(path)
    return path


@pytest.mark.parametrize("up", ["z", "y", "x"])
@pytest.mark.parametrize("units", ["m", "cm", "mm", "in"])
def test_each_unit_and_orientation_lands_on_the_metre_mesh(tmp_path, metres, units, up):
    path = write_as(metres, tmp_path, units, up)
    raw = trimesh.load(path, force="mesh")
    if units != "m" or up != "z":  # the file really is written otherwise
        assert not np.allclose(raw.bounds, metres.bounds, atol=1e-6)
    model = ObjectModel.from_file(path, units=units, up=up)
    assert np.allclose(model.mesh.vertices, metres.vertices, atol=1e-7)
    assert np.allclose(model.mesh.bounds, metres.bounds, atol=1e-7)
    assert model.mesh.volume == pytest.approx(metres.volume, rel=1e-6)


def test_rest_stable_sets_the_part_down_on_its_base(tmp_path, metres):
    """Tipped over in the file, the v-block comes back onto the pose trimesh finds most probable."""
    tipped = metres.copy()
    tipped.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))
    tipped.apply_translation([0.3, -0.2, 0.1])
    path = tmp_path / "tipped.stl"
    tipped.export(path)
    direct = ObjectModel.from_file(MESHES / "v_block.stl", rest=1)
    placed = ObjectModel.from_file(path, rest=1)
    assert placed.mesh.bounds[0, 2] == pytest.approx(0.0, abs=1e-9)  # resting on the table
    assert placed.height == pytest.approx(direct.height, abs=1e-7)
    assert placed.mesh.volume == pytest.approx(metres.volume, rel=1e-6)
    com = placed.mesh.center_mass
    assert abs(com[0]) < 1e-9 and abs(com[1]) < 1e-9  # centred over the origin
    assert com[2] == pytest.approx(metres.center_mass[2], abs=1e-7)  # the base down, as the metre file rests
    second = ObjectModel.from_file(path, rest=2)  # upside down: the same box, the mass higher
    assert second.mesh.center_mass[2] > com[2] + 1e-3
    with pytest.raises(Exception, match="stable resting pose"):
        ObjectModel.from_file(path, rest=10_000)


def task_text(mesh, extra: str) -> str:
    text = (TASKS / "table2" / "v_block.yaml").read_text()
    text = text.replace("  mesh: ../meshes/v_block.stl\n", f"  mesh: {mesh}\n{extra}")
    return text.replace("target: [0.0875, 0.075, 0.05]", "target: [0.02, 0.03, 0.05]")


def test_the_millimetre_warning_names_the_line_to_add(tmp_path, metres):
    path = write_as(metres, tmp_path, "mm", "z")
    task = tmp_path / "t.yaml"
    task.write_text(task_text(path, ""))
    _, diags = check_file(task)
    (w,) = [d for d in diags if "object.units" in d.message]
    assert w.severity == "warning" and (w.line, w.col) == (9, 9)
    assert "add the line `units: mm` (it is then " in w.message and "under `object:`" in w.message
    task.write_text(task_text(path, "  units: mm\n"))
    spec, diags = check_file(task)
    assert spec is not None and not [d for d in diags if "units" in d.message]


def test_a_mm_y_up_export_localizes_as_the_metre_part(tmp_path, metres):
    """Done-when: the same seed gives the same run on the CAD export and on the metre mesh."""
    cad = write_as(metres, tmp_path, "mm", "y")
    runs = []
    for mesh, extra in ((MESHES / "v_block.stl", "  rest: stable\n"), (cad, "  units: mm\n  up: y\n  rest: stable\n")):
        task = tmp_path / f"task{len(runs)}.yaml"
        task.write_text(task_text(mesh, extra))
        built, warnings = load_task(task, ["subtasks.S.particles=3000"])
        assert not warnings, [w.format() for w in warnings]
        runs.append(make_run(built, seed=4).run())
    a, b = runs
    assert a.localized and b.localized
    assert a.actions == b.actions
    assert a.estimate == pytest.approx(b.estimate, abs=1e-6)
    assert a.target_error_m == pytest.approx(b.target_error_m, abs=1e-6)
