"""Smoke tests of dolfinx_sph._compat on a small mesh, with physical checks where possible.

Run on DOLFINx 0.5.2 (Debian 12 host) and 0.9 (Debian 13 chroot, .ci/chroot-test), serially
and with mpirun -n 2.  Every public function of _compat must appear in COVERED.
"""

import inspect

import numpy as np
import pytest
import ufl
from mpi4py import MPI

import dolfinx
import dolfinx.fem
import dolfinx.io
import dolfinx.mesh

from dolfinx_sph import _compat

LX, LY = 2.0, 1.0
AREA = LX * LY
RHO = 7850.0

COVERED = {
    "vector_function_space", "dg0_space", "cell_dofs", "geometry_dofmap",
    "scatter_reverse_add", "scatter_forward", "assemble_vector_into",
    "entities_to_geometry", "create_mesh", "eval_expression", "vector_block_size",
    "vector_index_map", "write_meshtags",
}


@pytest.fixture(params=["triangle", "quadrilateral"])
def mesh(request):
    cell = getattr(dolfinx.mesh.CellType, request.param)
    return dolfinx.mesh.create_rectangle(MPI.COMM_WORLD, [[0.0, 0.0], [LX, LY]], [4, 2], cell)


def _num_owned_cells(mesh):
    return mesh.topology.index_map(mesh.topology.dim).size_local


def _allsum(comm, value):
    return comm.allreduce(float(value), op=MPI.SUM)


def test_every_compat_function_is_covered():
    public = {name for name, obj in vars(_compat).items()
              if inspect.isfunction(obj) and obj.__module__ == _compat.__name__
              and not name.startswith("_")}
    assert public - COVERED == set(), "add a smoke test for these _compat functions"


def test_version():
    assert _compat.DOLFINX_VERSION == tuple(int(p) for p in dolfinx.__version__.split(".")[:2])
    assert (0, 5) <= _compat.DOLFINX_VERSION < (0, 10)


def test_vector_function_space(mesh):
    V = _compat.vector_function_space(mesh)
    gdim = mesh.geometry.dim
    assert V.dofmap.index_map_bs == gdim
    assert dolfinx.fem.Function(V).ufl_shape == (gdim,)
    assert V.dofmap.index_map.size_global == 5 * 3          # P1: one node per vertex


@pytest.mark.parametrize("shape", [(), (2,), (3, 3)])
def test_dg0_space(mesh, shape):
    Q = _compat.dg0_space(mesh, shape)
    assert dolfinx.fem.Function(Q).ufl_shape == shape
    assert Q.dofmap.index_map_bs == int(np.prod(shape, dtype=int))
    assert Q.dofmap.index_map.size_global == mesh.topology.index_map(mesh.topology.dim).size_global
    dofs = _compat.cell_dofs(Q)
    assert dofs.shape[1] == 1
    n_local = Q.dofmap.index_map.size_local + Q.dofmap.index_map.num_ghosts
    assert sorted(dofs[:, 0]) == list(range(n_local))       # one block per local cell


def test_geometry_dofmap_gives_cell_areas(mesh):
    geom = _compat.geometry_dofmap(mesh)
    x = mesh.geometry.x
    n = _num_owned_cells(mesh)
    assert geom.ndim == 2 and geom.shape[0] >= n
    if mesh.topology.cell_type == dolfinx.mesh.CellType.quadrilateral:
        order = [0, 1, 3, 2]                                 # DOLFINx quads are tensor-ordered
    else:
        order = [0, 1, 2]
    assert geom.shape[1] == len(order)
    xy = x[geom[:n][:, order], :2]
    area = 0.5 * np.abs(np.sum(xy[:, :, 0] * np.roll(xy[:, :, 1], -1, axis=1)
                               - np.roll(xy[:, :, 0], -1, axis=1) * xy[:, :, 1], axis=1))
    assert np.all(area > 0)
    assert _allsum(mesh.comm, area.sum()) == pytest.approx(AREA)


def test_cell_dofs_match_geometry(mesh):
    V = _compat.vector_function_space(mesh)
    dofs = _compat.cell_dofs(V)
    geom = _compat.geometry_dofmap(mesh)
    assert dofs.shape == geom.shape                         # P1 on a P1 mesh
    dof_x = V.tabulate_dof_coordinates()
    np.testing.assert_allclose(dof_x[dofs], mesh.geometry.x[geom], atol=1e-14)


def _lumped_mass(mesh):
    V = _compat.vector_function_space(mesh)
    w = ufl.TestFunction(V)
    ones = ufl.as_vector([1.0] * mesh.geometry.dim)
    form = dolfinx.fem.form(RHO * ufl.inner(ones, w) * ufl.dx)
    m = dolfinx.fem.Function(V)
    m.x.array[:] = 0.0
    _compat.assemble_vector_into(m.x.array, form)
    return V, m


def test_assemble_and_scatter_reverse_lumped_mass(mesh):
    V, m = _lumped_mass(mesh)
    gdim = mesh.geometry.dim
    bs = V.dofmap.index_map_bs
    n_owned = V.dofmap.index_map.size_local * bs
    # Before the reverse scatter the owned + ghost entries hold the whole mass ...
    assert _allsum(mesh.comm, m.x.array.sum()) == pytest.approx(RHO * AREA * gdim)
    _compat.scatter_reverse_add(m)
    # ... after it the owned entries alone do: same global sum, per component rho * area.
    owned = m.x.array[:n_owned].reshape(-1, bs)
    for k in range(gdim):
        assert _allsum(mesh.comm, owned[:, k].sum()) == pytest.approx(RHO * AREA)
    assert np.all(owned > 0)


def test_scatter_reverse_counts_sharing_ranks(mesh):
    V = _compat.vector_function_space(mesh)
    f = dolfinx.fem.Function(V)
    f.x.array[:] = 1.0
    total = _allsum(mesh.comm, f.x.array.size)
    _compat.scatter_reverse_add(f)
    n_owned = V.dofmap.index_map.size_local * V.dofmap.index_map_bs
    assert _allsum(mesh.comm, f.x.array[:n_owned].sum()) == pytest.approx(total)
    if mesh.comm.size == 1:
        assert np.all(f.x.array == 1.0)


def test_scatter_forward_fills_ghosts(mesh):
    V = _compat.vector_function_space(mesh)
    imap, bs = V.dofmap.index_map, V.dofmap.index_map_bs
    n_local = imap.size_local + imap.num_ghosts
    nodes = imap.local_to_global(np.arange(n_local, dtype=np.int32))
    expected = (nodes[:, None] * bs + np.arange(bs)[None, :]).ravel().astype(float)
    f = dolfinx.fem.Function(V)
    f.x.array[:] = -1.0
    f.x.array[:imap.size_local * bs] = expected[:imap.size_local * bs]
    _compat.scatter_forward(f)
    np.testing.assert_array_equal(f.x.array, expected)


def _owned_exterior_facets(mesh):
    tdim = mesh.topology.dim
    mesh.topology.create_connectivity(tdim - 1, tdim)
    facets = dolfinx.mesh.exterior_facet_indices(mesh.topology)
    return facets[facets < mesh.topology.index_map(tdim - 1).size_local]


def test_same_api_both_versions(mesh):
    """meshtags, exterior_facet_indices, locate_* need no _compat entry (same in 0.5 and 0.9)."""
    tdim = mesh.topology.dim
    facets = _owned_exterior_facets(mesh)
    assert mesh.comm.allreduce(len(facets), op=MPI.SUM) == 2 * (4 + 2)
    left = dolfinx.mesh.locate_entities_boundary(mesh, tdim - 1, lambda x: np.isclose(x[0], 0.0))
    tags = dolfinx.mesh.meshtags(mesh, tdim - 1, left, np.full(len(left), 7, dtype=np.int32))
    assert tags.dim == tdim - 1 and np.all(tags.values == 7)
    V = _compat.vector_function_space(mesh)
    dofs = dolfinx.fem.locate_dofs_topological(V, tdim - 1, left)
    owned = dofs[dofs < V.dofmap.index_map.size_local]
    assert mesh.comm.allreduce(len(owned), op=MPI.SUM) == 3           # nodes on x = 0
    assert np.allclose(V.tabulate_dof_coordinates()[dofs, 0], 0.0)


def test_entities_to_geometry_perimeter(mesh):
    tdim = mesh.topology.dim
    facets = _owned_exterior_facets(mesh)
    nodes = _compat.entities_to_geometry(mesh, tdim - 1, facets)
    assert nodes.shape == (len(facets), 2)
    ends = mesh.geometry.x[nodes]
    length = np.linalg.norm(ends[:, 1] - ends[:, 0], axis=1).sum()
    assert _allsum(mesh.comm, length) == pytest.approx(2 * (LX + LY))
    empty = _compat.entities_to_geometry(mesh, tdim - 1, np.zeros(0, dtype=np.int32))
    assert empty.shape == (0, 2)
    assert _compat.entities_to_geometry(mesh, tdim, np.zeros(0, dtype=np.int32)).shape == \
        (0, _compat.geometry_dofmap(mesh).shape[1])


@pytest.mark.parametrize("cell_type", ["triangle", "quadrilateral", dolfinx.mesh.CellType.triangle])
def test_create_mesh_from_arrays(cell_type):
    comm = MPI.COMM_WORLD
    n = 2                                                    # n x n unit square on rank 0 only
    name = cell_type if isinstance(cell_type, str) else cell_type.name
    xs = np.linspace(0.0, 1.0, n + 1)
    X, Y = np.meshgrid(xs, xs)
    x = np.c_[X.ravel(), Y.ravel()]
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    quads = np.c_[idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, :-1].ravel(),
                  idx[1:, 1:].ravel()]
    cells = quads if name == "quadrilateral" else np.r_[quads[:, [0, 1, 2]], quads[:, [1, 3, 2]]]
    ncells = len(cells)
    if comm.rank != 0:
        x, cells = x[:0], cells[:0]
    mesh = _compat.create_mesh(comm, cells, x, cell_type)
    assert mesh.topology.cell_type.name == name
    assert mesh.geometry.dim == 2
    assert mesh.topology.index_map(2).size_global == ncells
    # the mesh's own volume form: area 1
    one = dolfinx.fem.form(dolfinx.fem.Constant(mesh, 1.0) * ufl.dx(domain=mesh))
    assert comm.allreduce(dolfinx.fem.assemble_scalar(one), op=MPI.SUM) == pytest.approx(1.0)


def test_eval_expression_divergence(mesh):
    V = _compat.vector_function_space(mesh)
    u = dolfinx.fem.Function(V)
    u.interpolate(lambda x: np.vstack([x[0], 2.0 * x[1]]))      # div u = 3
    triangle = mesh.topology.cell_type == dolfinx.mesh.CellType.triangle
    centre = [1 / 3, 1 / 3] if triangle else [0.5, 0.5]
    expr = dolfinx.fem.Expression(ufl.div(u), np.array([centre]))
    cells = np.arange(_num_owned_cells(mesh), dtype=np.int32)
    values = _compat.eval_expression(expr, mesh, cells)
    assert values.shape == (len(cells), 1)
    np.testing.assert_allclose(values, 3.0)


def test_vector_block_size_and_index_map(mesh):
    V = _compat.vector_function_space(mesh)
    f = dolfinx.fem.Function(V)
    assert _compat.vector_block_size(f.x) == mesh.geometry.dim
    imap = _compat.vector_index_map(f.x)
    assert imap.size_local == V.dofmap.index_map.size_local
    assert f.x.array.size == (imap.size_local + imap.num_ghosts) * mesh.geometry.dim


def test_xdmf_functions_and_meshtags(mesh, tmp_path):
    """XDMFFile.write_function (P1 vector, DG0 scalar and tensor) is the same call on both
    versions; write_meshtags differs."""
    comm = mesh.comm
    path = comm.bcast(str(tmp_path / "compat.xdmf") if comm.rank == 0 else None, root=0)
    tdim = mesh.topology.dim
    u = dolfinx.fem.Function(_compat.vector_function_space(mesh), name="velocity")
    u.interpolate(lambda x: np.vstack([x[0], x[1]]))
    p = dolfinx.fem.Function(_compat.dg0_space(mesh), name="pressure")
    p.x.array[:] = 1.0
    s = dolfinx.fem.Function(_compat.dg0_space(mesh, (3, 3)), name="stress")
    s.x.array[:] = 2.0
    left = dolfinx.mesh.locate_entities_boundary(mesh, tdim - 1, lambda x: np.isclose(x[0], 0.0))
    tags = dolfinx.mesh.meshtags(mesh, tdim - 1, left, np.full(len(left), 1, dtype=np.int32))
    tags.name = "left_edge"
    with dolfinx.io.XDMFFile(comm, path, "w") as xdmf:
        xdmf.write_mesh(mesh)
        _compat.write_meshtags(xdmf, tags, mesh)
        for t in (0.0, 1e-6):
            for f in (u, p, s):
                xdmf.write_function(f, t)
    comm.barrier()
    text = open(path).read()
    for name in ("left_edge", "velocity", "pressure", "stress"):
        assert name in text
    assert text.count('Attribute Name="stress"') == 2        # two time steps
