"""Every difference between the supported DOLFINx versions (0.5.2 to 0.9), and nothing else.

The rest of the package calls these functions and never branches on the DOLFINx version.
"""

import numpy as np

import dolfinx
import dolfinx.fem
import dolfinx.mesh

DOLFINX_VERSION = tuple(int(part) for part in dolfinx.__version__.split(".")[:2])

# 0.7 turned dofmaps into 2-D arrays and replaced VectorFunctionSpace by functionspace().
_NEW_API = DOLFINX_VERSION >= (0, 7)


def vector_function_space(mesh, degree=1):
    """Continuous Lagrange vector space of the mesh's geometric dimension."""
    gdim = mesh.geometry.dim
    if _NEW_API:
        return dolfinx.fem.functionspace(mesh, ("Lagrange", degree, (gdim,)))
    return dolfinx.fem.VectorFunctionSpace(mesh, ("Lagrange", degree))


def dg0_space(mesh, shape=()):
    """Cell-wise constant space with values of the given shape (() scalar, (d, d) tensor)."""
    if _NEW_API:
        return dolfinx.fem.functionspace(mesh, ("DG", 0, tuple(shape)))
    if shape == ():
        return dolfinx.fem.FunctionSpace(mesh, ("DG", 0))
    if len(shape) == 1:
        return dolfinx.fem.VectorFunctionSpace(mesh, ("DG", 0), dim=shape[0])
    return dolfinx.fem.TensorFunctionSpace(mesh, ("DG", 0), shape=tuple(shape))


def _as_2d(adjacency_or_array, width):
    if isinstance(adjacency_or_array, np.ndarray):
        return adjacency_or_array.reshape(-1, width)
    return adjacency_or_array.array.reshape(-1, width)


def cell_dofs(V):
    """Block (node) indices of every local cell's dofs, shape (num_cells, dofs_per_cell)."""
    width = V.dofmap.dof_layout.num_dofs
    return _as_2d(V.dofmap.list, width)


def geometry_dofmap(mesh):
    """Geometry node indices of every local cell, shape (num_cells, nodes_per_cell)."""
    dofmap = mesh.geometry.dofmap
    if isinstance(dofmap, np.ndarray):
        return dofmap
    return _as_2d(dofmap, _geometry_nodes(mesh, mesh.topology.dim))


if DOLFINX_VERSION >= (0, 8):
    from dolfinx.la import InsertMode as _Mode
else:
    from dolfinx.la import ScatterMode as _Mode


def scatter_reverse_add(function):
    """Add the ghost entries of a Function's vector into their owners."""
    function.x.scatter_reverse(_Mode.add)


def scatter_forward(function):
    """Copy owned entries of a Function's vector to the ranks that ghost them."""
    function.x.scatter_forward()


def assemble_vector_into(array, form):
    """Assemble a linear form into a preallocated local array (owned then ghost entries)."""
    dolfinx.fem.assemble_vector(array, form)


def _parameters(function):
    # Parameter names of a Python function; () for a C++ builtin (0.5's bound methods).
    import inspect
    try:
        return tuple(inspect.signature(function).parameters)
    except (TypeError, ValueError):
        return ()


def _cpp_mesh(mesh):
    # 0.5 wraps the C++ mesh in Mesh._mesh; 0.7+ in Mesh._cpp_object.
    return getattr(mesh, "_cpp_object", None) or mesh._mesh


def _geometry_nodes(mesh, dim):
    # Geometry nodes on the closure of one entity of dimension dim (cmap.dim is 0.7+ only).
    layout = mesh.geometry.cmap.create_dof_layout()
    return layout.num_dofs if dim == mesh.topology.dim else layout.num_entity_closure_dofs(dim)


def entities_to_geometry(mesh, dim, entities, orient=False):
    """Geometry node indices of the given local entities, shape (len(entities), nodes)."""
    entities = np.asarray(entities, dtype=np.int32)
    if entities.size == 0:
        # 0.9.0 dies with SIGFPE on an empty entity list (a rank owning no such facet).
        return np.zeros((0, _geometry_nodes(mesh, dim)), dtype=np.int32)
    if hasattr(dolfinx.mesh, "entities_to_geometry"):                   # 0.9
        return dolfinx.mesh.entities_to_geometry(mesh, dim, entities, orient)
    return dolfinx.cpp.mesh.entities_to_geometry(_cpp_mesh(mesh), dim, entities, orient)


def create_mesh(comm, cells, x, cell_type):
    """Mesh of affine Lagrange cells from arrays: cells (num_cells, vertices) global node
    indices, x (num_nodes, gdim); cell_type a name ("triangle") or dolfinx.mesh.CellType.
    Ranks may pass empty arrays; the mesh is partitioned over comm."""
    name = cell_type if isinstance(cell_type, str) else cell_type.name
    x = np.asarray(x, dtype=np.float64)
    gdim = x.shape[1]
    cells = np.asarray(cells, dtype=np.int64)
    if _NEW_API:
        import basix.ufl
        element = basix.ufl.element("Lagrange", name, 1, shape=(gdim,))
        return dolfinx.mesh.create_mesh(comm, cells, x, element)
    import ufl
    cell = ufl.Cell(name, geometric_dimension=gdim)
    return dolfinx.mesh.create_mesh(comm, cells, x,
                                    ufl.Mesh(ufl.VectorElement("Lagrange", cell, 1)))


def eval_expression(expression, mesh, cells):
    """Evaluate a dolfinx.fem.Expression on local cells: shape (len(cells), points * values)."""
    cells = np.asarray(cells, dtype=np.int32)
    if "mesh" in _parameters(type(expression).eval):                    # 0.9: eval(mesh, cells)
        return expression.eval(mesh, cells)
    return expression.eval(cells)


def vector_block_size(vector):
    """Block size of a dolfinx.la.Vector (0.5: .bs, 0.9: .block_size)."""
    return vector.block_size if hasattr(vector, "block_size") else vector.bs


def vector_index_map(vector):
    """IndexMap of a dolfinx.la.Vector (0.5: .map, 0.9: .index_map)."""
    return vector.index_map if hasattr(vector, "index_map") else vector.map


def write_meshtags(xdmf, tags, mesh):
    """Write MeshTags to an open XDMFFile that already holds mesh."""
    if "x" in _parameters(type(xdmf).write_meshtags):                   # 0.9: (tags, geometry)
        xdmf.write_meshtags(tags, mesh.geometry)
    else:
        xdmf.write_meshtags(tags)
