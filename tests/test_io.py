"""Output: XDMF time series and CSV histories are written only when asked for."""

import csv
import os
import xml.etree.ElementTree as ET

import numpy as np
import pytest
from mpi4py import MPI

import dolfinx.mesh

from dolfinx_sph import ExplicitSolid, Simulation
from dolfinx_sph.io import CellProbe, CSVHistory, XDMFOutput
from dolfinx_sph.materials import elastic_aluminium


def shared_tmp(tmp_path_factory):
    return MPI.COMM_WORLD.bcast(str(tmp_path_factory.mktemp("io")), root=0)


def make_solid():
    mesh = dolfinx.mesh.create_rectangle(MPI.COMM_WORLD, [[0, 0], [1e-2, 2e-3]], [10, 2],
                                         dolfinx.mesh.CellType.quadrilateral)
    solid = ExplicitSolid(mesh, elastic_aluminium())
    solid.set_initial_velocity(lambda x: np.stack([10.0 * (x[0] / 1e-2 - 0.5),
                                                   np.zeros(x.shape[1])]))
    return solid


def test_xdmf_series_has_every_field_and_time(tmp_path_factory):
    folder = shared_tmp(tmp_path_factory)
    solid = make_solid()
    path = os.path.join(folder, "fields.xdmf")
    fields = ("displacement", "velocity", "stress", "pressure", "von_mises", "plastic_strain",
              "damage", "density")
    out = XDMFOutput(solid, path, fields=fields)
    sim = Simulation(solid=solid, cfl=0.5)
    times = []

    def write(s):
        out.write(s.t)
        times.append(s.t)

    sim.run(5e-7, callback=write, every=3)
    out.close()
    MPI.COMM_WORLD.barrier()
    root = ET.parse(path).getroot()
    names = {a.get("Name") for a in root.iter("Attribute")}
    assert set(fields) <= names
    written = sorted({float(t.get("Value")) for t in root.iter("Time")})
    assert np.allclose(written, sorted(set(times)), rtol=1e-6)


def test_csv_history_and_probe(tmp_path_factory):
    folder = shared_tmp(tmp_path_factory)
    solid = make_solid()
    probe = CellProbe(solid, [5e-3, 1e-3])
    history = CSVHistory(os.path.join(folder, "h.csv"), ("time", "sxx", "kinetic"))
    sim = Simulation(solid=solid, cfl=0.5)
    rows = []

    def record(s):
        row = (s.t, probe.stress(0, 0), s.solid.energy["kinetic"])
        rows.append(row)
        history.write(row)

    sim.run(5e-7, callback=record)
    history.close()
    MPI.COMM_WORLD.barrier()
    with open(os.path.join(folder, "h.csv")) as f:
        table = list(csv.reader(f))
    assert table[0] == ["time", "sxx", "kinetic"]
    assert np.allclose(np.array(table[1:], dtype=float), np.array(rows), rtol=1e-9)
    # The stretching bar is in tension at its centre.
    assert rows[-1][1] > 0


def test_no_output_requested_writes_nothing(tmp_path_factory, monkeypatch):
    folder = shared_tmp(tmp_path_factory)
    monkeypatch.chdir(folder)
    MPI.COMM_WORLD.barrier()
    Simulation(solid=make_solid(), cfl=0.5).run(2e-7)
    MPI.COMM_WORLD.barrier()
    assert os.listdir(folder) == []


def test_particle_series_reads_back_with_every_rank_and_field(tmp_path_factory):
    """Each rank writes its owned particles; the PVD lists every rank's file per instant,
    and the files read back hold the positions and fields that were written."""
    import meshio

    from dolfinx_sph.io import ParticleOutput
    from dolfinx_sph.sph import box

    comm = MPI.COMM_WORLD
    folder = shared_tmp(tmp_path_factory)
    ps = box([0.0, 0.0], [1e-3, 1e-3], 1e-4, 2700.0, velocity=[3.0, -1.0])
    mine = ps.select(np.flatnonzero(np.arange(ps.n_owned) % comm.size == comm.rank))
    mine.p[:] = 1e6 * mine.x[:, 0]
    out = ParticleOutput(mine, os.path.join(folder, "p.pvd"), fields=("velocity", "pressure"),
                         comm=comm)
    out.write(0.0)
    mine.x[:, 1] += 1e-4
    out.write(1e-6)
    comm.barrier()
    if comm.rank == 0:
        entries = ET.parse(os.path.join(folder, "p.pvd")).getroot().findall(".//DataSet")
        assert len(entries) == 2 * comm.size
        assert {float(e.get("timestep")) for e in entries} == {0.0, 1e-6}
        total = 0
        for e in entries[-comm.size:]:
            data = meshio.read(os.path.join(folder, e.get("file")))
            total += len(data.points)
            assert np.allclose(data.point_data["velocity"][:, :2], [3.0, -1.0])
            assert np.allclose(data.point_data["pressure"], 1e6 * data.points[:, 0])
            assert data.points[:, 1].min() > 1e-4  # the second instant, moved
        assert total == ps.n_owned
    try:
        ParticleOutput(mine, os.path.join(folder, "p.vtu"))
    except ValueError as err:
        assert ".pvd" in str(err)
    else:
        raise AssertionError("a non-.pvd path was accepted")


def test_resumed_series_go_on_where_the_first_run_stopped(tmp_path_factory):
    """A run resumed from a checkpoint appends to its XDMF series (the mesh is not written
    again, nor the instants already there) and its particle series keeps the earlier
    instants and file numbers; appending to a series that is not there is refused."""
    from dolfinx_sph.io import ParticleOutput
    from dolfinx_sph.sph import box

    comm = MPI.COMM_WORLD
    folder = shared_tmp(tmp_path_factory)
    solid = make_solid()
    path = os.path.join(folder, "resumed.xdmf")
    first = XDMFOutput(solid, path, fields=("velocity", "pressure"))
    first.write(0.0)
    first.write(1e-6)  # a run stopped after its last checkpoint wrote this already
    first.close()
    again = XDMFOutput(solid, path, fields=("velocity", "pressure"), append=True)
    again.write(1e-6)
    again.write(2e-6)
    again.close()
    comm.barrier()
    root = ET.parse(path).getroot()
    assert sum(1 for g in root.iter("Grid") if g.get("Name") == "mesh") == 1
    for name in ("velocity", "pressure"):
        series = [g for g in root.iter("Grid") if g.get("Name") == name
                  and g.get("GridType") == "Collection"]
        assert len(series) == 1
        assert [float(t.get("Value")) for t in series[0].iter("Time")] == [0.0, 1e-6, 2e-6]
    with pytest.raises(FileNotFoundError, match="no XDMF series"):
        XDMFOutput(solid, os.path.join(folder, "absent.xdmf"), append=True)

    ps = box([0.0, 0.0], [1e-3, 1e-3], 1e-4, 2700.0)
    mine = ps.select(np.flatnonzero(np.arange(ps.n_owned) % comm.size == comm.rank))
    pvd = os.path.join(folder, "resumed.pvd")
    before = ParticleOutput(mine, pvd, fields=("velocity",), comm=comm)
    before.write(0.0)
    before.write(1e-6)
    after = ParticleOutput(mine, pvd, fields=("velocity",), comm=comm, times=before.times)
    after.write(2e-6)
    comm.barrier()
    if comm.rank == 0:
        entries = ET.parse(pvd).getroot().findall(".//DataSet")
        assert [float(e.get("timestep")) for e in entries[::comm.size]] == [0.0, 1e-6, 2e-6]
        assert entries[-1].get("file") == f"resumed_r{comm.size - 1}_00002.vtu"
        assert all(os.path.exists(os.path.join(folder, e.get("file"))) for e in entries)
