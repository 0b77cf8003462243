"""``camfit mesh FILE [--json] [--inside x,y,z ...]``, through camfit.cli.main.main and one real subprocess."""

import json
import subprocess
import sys

import numpy as np
import pytest
import trimesh

from camfit.cli.main import main
from camfit.mesh._mesh import Mesh
from camfit.mesh._io import write_mesh
from camfit.mesh._shapes import icosphere, torus

REQUIRED = ("vertices", "triangles", "edges", "boundary_edges", "non_manifold_edges", "components",
            "euler_characteristic", "coherent")


def _run(capsys, argv):
    rc = main(argv)
    out, err = capsys.readouterr()
    return rc, out, err


def test_json_report_of_a_torus_written_by_trimesh(tmp_path, capsys):
    m = torus(1.0, 0.3, 16, 8)
    path = tmp_path / "torus.ply"
    tm = trimesh.Trimesh(m.vertices, m.triangles, process=False)
    tm.export(path)
    rc, out, err = _run(capsys, ["mesh", str(path), "--json",
                                 "--inside", "1,0,0", "0,0,0", "-1,0.05,0", "0,0,-1", "--inside=2,0,0"])
    assert rc == 0 and err == ""
    d = json.loads(out)
    assert all(k in d for k in REQUIRED)
    assert (d["vertices"], d["triangles"]) == (len(tm.vertices), len(tm.faces))
    assert d["edges"] == len(tm.edges_unique)
    assert d["euler_characteristic"] == tm.euler_number == 0
    assert d["boundary_edges"] == d["non_manifold_edges"] == 0
    assert d["components"] == 1 and d["coherent"] is True
    assert d["component_reports"][0]["genus"] == 1
    # On the tube's centre circle: inside; the hole and far away: outside (the order given).
    assert d["inside"] == [True, False, True, True, False]


def test_incoherent_mesh_gives_null_inside(tmp_path, capsys):
    m = icosphere(2)
    path = tmp_path / "holed.obj"
    write_mesh(path, Mesh(m.vertices, np.delete(m.triangles, 0, axis=0)))
    rc, out, _ = _run(capsys, ["mesh", str(path), "--json", "--inside", "0,0,0", "5,5,5"])
    assert rc == 0
    d = json.loads(out)
    assert d["coherent"] is False and d["boundary_edges"] == 3 and d["boundary_loops"] == 1
    assert d["euler_characteristic"] == 1
    assert d["inside"] == [None, None]
    assert "boundary" in d["inside_undefined"]


def test_text_output_is_readable(tmp_path, capsys):
    path = tmp_path / "s.ply"
    write_mesh(path, icosphere(1), binary=False)
    rc, out, _ = _run(capsys, ["mesh", str(path), "--inside", "0,0,0"])
    assert rc == 0
    lines = out.splitlines()
    assert any(ln.split() == ["vertices", "42"] for ln in lines)
    assert any(ln.split() == ["euler_characteristic", "2"] for ln in lines)
    assert any(ln.split() == ["coherent", "yes"] for ln in lines)
    assert "point (0, 0, 0): inside" in out


@pytest.mark.parametrize("argv,word", [
    (["mesh", "{d}/missing.obj"], "cannot be read"),
    (["mesh", "{d}/bad.stl"], ".obj or .ply"),
    (["mesh", "{d}/ok.obj", "--inside", "1,2"], "--inside"),
    (["mesh", "{d}/ok.obj", "--inside", "a,b,c"], "--inside"),
])
def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys, argv, word):
    write_mesh(tmp_path / "ok.obj", icosphere(0))
    (tmp_path / "bad.stl").write_text("solid")
    rc, out, err = _run(capsys, [a.format(d=tmp_path) for a in argv])
    assert rc == 2 and out == ""
    assert len(err.strip().splitlines()) == 1 and word in err and err.startswith("camfit mesh: error:")


def test_subprocess_entry_point(tmp_path):
    path = tmp_path / "s.obj"
    write_mesh(path, icosphere(1))
    proc = subprocess.run([sys.executable, "-m", "camfit.cli.main", "mesh", str(path), "--json"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    d = json.loads(proc.stdout)
    assert d["coherent"] is True and d["euler_characteristic"] == 2 and d["triangles"] == 80
