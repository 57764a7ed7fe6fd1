"""Output: XDMF time series of mesh fields and CSV time histories.

Nothing here runs unless a writer is created: a scene that asks for no output does no I/O.
"""

import csv
import logging
import os
import xml.etree.ElementTree as ET

import numpy as np
from mpi4py import MPI

import dolfinx
import dolfinx.fem
import dolfinx.io

from dolfinx_sph import _compat

logger = logging.getLogger(__name__)

#: Mesh fields the XDMF writer knows.
MESH_FIELDS = ("displacement", "velocity", "stress", "pressure", "von_mises",
               "plastic_strain", "damage", "density")


class XDMFOutput:
    """XDMF time series of an ExplicitSolid's fields on its reference mesh.

    The mesh is written once in its reference configuration; the displacement field
    carries the motion (use ParaView's "Warp By Vector" to see the deformed body).

    Args:
        solid: The ExplicitSolid to write.
        path: Output file name (".xdmf"); its folder is created.
        fields: Names from :data:`MESH_FIELDS`.
        append: Add to the series already in ``path`` (a run resumed from a checkpoint)
            instead of starting it anew with the mesh. Instants up to the last one in the
            file are not written again: a run that stopped after its last checkpoint has
            written them already.
    """

    def __init__(self, solid, path, *, fields=("displacement", "velocity", "stress",
                                               "plastic_strain", "damage"), append=False):
        unknown = [f for f in fields if f not in MESH_FIELDS]
        if unknown:
            raise ValueError(f"unknown output fields {unknown}: choose from {MESH_FIELDS}")
        self.solid = solid
        self.fields = tuple(fields)
        if solid.comm.rank == 0:
            os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
        solid.comm.barrier()
        if append and not os.path.exists(path):
            raise FileNotFoundError(f"no XDMF series '{path}' to append to: resume in the "
                                    "output folder of the run that wrote it")
        last = _last_instant(path, solid.comm) if append else None
        self._file = dolfinx.io.XDMFFile(solid.comm, path, "a" if append else "w")
        if not append:
            geometry = solid.mesh.geometry.x
            current = geometry[solid._geometry_node, :solid.gdim].copy()
            geometry[solid._geometry_node, :solid.gdim] = solid.X0
            self._file.write_mesh(solid.mesh)
            geometry[solid._geometry_node, :solid.gdim] = current
        g = solid.gdim
        self._last_time = last
        self._cell_functions = {}
        for name in self.fields:
            if name in ("displacement", "velocity"):
                continue
            shape = (g, g) if name == "stress" else ()
            fn = dolfinx.fem.Function(_compat.dg0_space(solid.mesh, shape), name=name)
            dofs = _compat.cell_dofs(fn.function_space)[:solid.num_cells, 0]
            self._cell_functions[name] = (fn, dofs)

    def _cell_values(self, name):
        st = self.solid.state
        g = self.solid.gdim
        if name == "stress":
            return self.solid.cauchy_stress()[:, :g, :g].reshape(-1, g * g)
        if name == "pressure":
            return st.p
        if name == "von_mises":
            return np.sqrt(1.5 * np.einsum("cij,cij->c", st.S, st.S))
        if name == "plastic_strain":
            return st.eps_p
        if name == "damage":
            return st.damage
        return st.rho

    def write(self, t):
        """Write every requested field at time t (ignored at or before the last instant
        written)."""
        if self._last_time is not None and t <= self._last_time:
            return
        self._last_time = t
        self.solid.sync_geometry()
        for name in self.fields:
            if name == "displacement":
                self._file.write_function(self.solid.displacement, t)
            elif name == "velocity":
                self._file.write_function(self.solid.velocity, t)
            else:
                fn, dofs = self._cell_functions[name]
                values = self._cell_values(name)
                width = values.size // max(len(dofs), 1) if len(dofs) else 1
                fn.x.array.reshape(-1, width)[dofs] = values.reshape(len(dofs), width)
                _compat.scatter_forward(fn)
                self._file.write_function(fn, t)

    def close(self):
        """Close the file."""
        self._file.close()


def _last_instant(path, comm):
    """The latest time in an XDMF series, None before its first instant (collective)."""
    times = None
    if comm.rank == 0:
        times = [float(t.get("Value")) for t in ET.parse(path).getroot().iter("Time")]
    times = comm.bcast(times, root=0)
    return max(times) if times else None


#: Particle fields the VTU writer knows (besides the positions).
PARTICLE_FIELDS = ("velocity", "density", "pressure", "von_mises", "plastic_strain",
                   "damage", "burn", "body")


class ParticleOutput:
    """ParaView series of particles: one VTU file per instant and a PVD collection.

    Every rank writes its owned particles into its own VTU file (``name_r<rank>_<k>.vtu``);
    the PVD file (rank 0) lists them as parts of each instant, so ParaView shows the whole
    cloud. meshio writes the files.

    Args:
        particles: :class:`~dolfinx_sph.sph.SPHSolver` or
            :class:`~dolfinx_sph.parallel.DistributedSPH` (or a ParticleSet).
        path: PVD file name (".pvd"); its folder is created.
        fields: Names from :data:`PARTICLE_FIELDS`.
        comm: Communicator of the particles.
        times: Instants already written to this series (:attr:`times` of the run resumed
            from a checkpoint): the collection keeps them and the numbering goes on.
    """

    def __init__(self, particles, path, *, fields=("velocity", "pressure", "plastic_strain",
                                                   "damage"), comm=MPI.COMM_WORLD, times=()):
        unknown = [f for f in fields if f not in PARTICLE_FIELDS]
        if unknown:
            raise ValueError(f"unknown particle fields {unknown}: choose from {PARTICLE_FIELDS}")
        if not path.endswith(".pvd"):
            raise ValueError(f"particle output path {path!r} must end with .pvd")
        import meshio  # only a scene that writes particles needs it
        self._meshio = meshio
        self.particles = particles
        self.fields = tuple(fields)
        self.comm = comm
        self.path = path
        self.folder = os.path.dirname(os.path.abspath(path))
        self.stem = os.path.splitext(os.path.basename(path))[0]
        if comm.rank == 0:
            os.makedirs(self.folder, exist_ok=True)
        comm.barrier()
        self._entries = [float(t) for t in times]

    @property
    def times(self):
        """The instants written so far, in order."""
        return list(self._entries)

    def _set(self):
        owner = getattr(self.particles, "solver", self.particles)
        return getattr(owner, "ps", owner)

    def _values(self, ps, name):
        n = ps.n_owned
        if name == "velocity":
            return _pad3(ps.v[:n])
        if name == "density":
            return ps.rho[:n]
        if name == "pressure":
            return ps.p[:n]
        if name == "von_mises":
            return np.sqrt(1.5 * np.einsum("pij,pij->p", ps.S[:n], ps.S[:n]))
        if name == "plastic_strain":
            return ps.eps_p[:n]
        if name == "burn":
            return ps.burn[:n]
        if name == "body":
            return ps.body[:n].astype(np.float64)
        return ps.damage[:n]

    def write(self, t):
        """Write the owned particles of every rank at time t."""
        ps = self._set()
        k = len(self._entries)
        name = f"{self.stem}_r{self.comm.rank}_{k:05d}.vtu"
        n = ps.n_owned
        points = _pad3(ps.x[:n])
        cells = [("vertex", np.arange(n, dtype=np.int64)[:, None])]
        data = {f: self._values(ps, f) for f in self.fields}
        self._meshio.write(os.path.join(self.folder, name),
                           self._meshio.Mesh(points, cells, point_data=data))
        self._entries.append(float(t))
        if self.comm.rank == 0:
            self._write_collection()

    def _write_collection(self):
        lines = ['<?xml version="1.0"?>',
                 '<VTKFile type="Collection" version="0.1">', "  <Collection>"]
        for k, t in enumerate(self._entries):
            for rank in range(self.comm.size):
                lines.append(f'    <DataSet timestep="{t:.10e}" part="{rank}" '
                             f'file="{self.stem}_r{rank}_{k:05d}.vtu"/>')
        lines += ["  </Collection>", "</VTKFile>", ""]
        with open(self.path, "w") as out:
            out.write("\n".join(lines))


def _pad3(a):
    """Vectors with 3 components (ParaView's convention for 2-D data)."""
    if a.shape[1] == 3:
        return np.ascontiguousarray(a)
    return np.hstack([a, np.zeros((len(a), 3 - a.shape[1]))])


class CSVHistory:
    """Time history written by rank 0, one row per call, flushed so a crash keeps the rows.

    Args:
        path: CSV file name; its folder is created.
        columns: Column names (the first is usually "time").
        comm: Communicator; only its rank 0 writes.
    """

    def __init__(self, path, columns, *, comm=MPI.COMM_WORLD):
        self.columns = tuple(columns)
        self.comm = comm
        self._file = None
        if comm.rank == 0:
            os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
            self._file = open(path, "w", newline="")
            self._writer = csv.writer(self._file)
            self._writer.writerow(self.columns)

    def write(self, row):
        """Append one row (a mapping from column name to value, or a sequence)."""
        values = [row[c] for c in self.columns] if isinstance(row, dict) else list(row)
        if len(values) != len(self.columns):
            raise ValueError(f"row has {len(values)} values for {len(self.columns)} columns")
        if self._file is not None:
            self._writer.writerow([f"{float(v):.10e}" for v in values])
            self._file.flush()

    def close(self):
        """Close the file."""
        if self._file is not None:
            self._file.close()


class CellProbe:
    """Cell-averaged quantity of the cells whose centroids lie within a radius of a point.

    Args:
        solid: The ExplicitSolid to probe.
        point: Probe position in the reference configuration, m.
        radius: Cells with reference centroids closer than this are averaged (volume
            weighted); default: the nearest cell only.
    """

    def __init__(self, solid, point, *, radius=None):
        self.solid = solid
        centroids = solid.X0[solid.cells].mean(axis=1)
        point = np.asarray(point, dtype=np.float64)[:solid.gdim]
        distance = np.linalg.norm(centroids - point, axis=1)
        if radius is None:
            nearest = distance.min() if distance.size else np.inf
            best = solid.comm.allreduce(nearest, op=MPI.MIN)
            self.cells = np.flatnonzero(distance == best)[:1] if nearest == best else \
                np.zeros(0, dtype=np.int64)
            if solid.comm.allreduce(len(self.cells), op=MPI.SUM) > 1:
                # Equidistant cells on several ranks: keep the lowest rank's.
                owner = solid.comm.allreduce(solid.comm.rank if len(self.cells) else
                                             solid.comm.size, op=MPI.MIN)
                if solid.comm.rank != owner:
                    self.cells = np.zeros(0, dtype=np.int64)
        else:
            self.cells = np.flatnonzero(distance < radius)
        if solid.comm.allreduce(len(self.cells), op=MPI.SUM) == 0:
            raise ValueError(f"no cell centroid within radius {radius} of {point.tolist()}: "
                             "increase the radius or move the probe into the mesh")

    def stress(self, i=0, j=0):
        """Volume-averaged Cauchy stress component sigma_ij over the probe's cells, Pa."""
        sigma = self.solid.cauchy_stress()[self.cells, i, j]
        vol = self.solid.volume[self.cells]
        local = np.array([np.sum(sigma * vol), np.sum(vol)])
        total = np.empty(2)
        self.solid.comm.Allreduce(local, total, op=MPI.SUM)
        return total[0] / total[1]
