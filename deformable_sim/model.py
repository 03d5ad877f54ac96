"""Model, State and Control: the irregular surface mass-spring model.

A :class:`Model` is built once from a validated :class:`SurfaceMesh` and a
:class:`Material` by :func:`build_model`; it holds topology and per-node /
per-spring properties estimated as in METHOD.md (eq. 1-3, Van Gelder surface
stiffness, schemes A, B, C). A :class:`State` holds what changes every step.
Integrators (``deformable_sim.integrators``) step a State.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
import enum
import warnings
from typing import Sequence

import numpy as np

from deformable_haptics_common.validation import check_real

from .kernels import contact_point_forces
from .mesh import MeshError, SurfaceMesh, check_centre, unique_edges
from .volume import mesh_volume

__all__ = [
    'Scheme', 'Material', 'Model', 'State', 'Control', 'build_model', 'estimate_properties',
    'tetra_volumes', 'surface_spring_stiffness', 'CentreMode', 'rigid_gravity_stiffness',
]


class Scheme(enum.Enum):
    """How mass and inner-spring stiffness are distributed over the nodes.

    A: uniform mass M/N and uniform inner stiffness (regular estimation).
    B: irregular mass (eq. 1-2), uniform inner stiffness.
    C: irregular mass (eq. 1-2) and irregular inner stiffness (eq. 3): the paper's.
    C_BARYCENTRIC: eq. 1 with C_i^t = 1/3 (no distance correction), eq. 3 stiffness.
    C_RIGID: eq. 1-2 masses and K_i = m_i K_eq3 / M (K_eq3: eq. 3's total stiffness),
        so m_i / K_i is one number and gravity translates any body rigidly, keeping
        its volume, also where the surface is not star-shaped (beyond the paper; see
        :func:`rigid_gravity_stiffness` for the derivation). Equals C on a sphere.
    """

    A = 'A'
    B = 'B'
    C = 'C'
    C_BARYCENTRIC = 'C_barycentric'
    C_RIGID = 'C_rigid'

    @classmethod
    def parse(cls, value: 'Scheme | str') -> 'Scheme':
        """Accept a Scheme or its name/value (case-insensitive)."""
        if isinstance(value, cls):
            return value
        if isinstance(value, str):
            for s in cls:
                if value.strip().lower() in (s.value.lower(), s.name.lower()):
                    return s
        raise ValueError(f'scheme must be one of {[s.value for s in cls]}, got {value!r}')


class CentreMode(enum.Enum):
    """What to do when some centre-triangle tetrahedra have negative volume.

    That happens when the surface is not star-shaped around the centre (the
    paper assumes a convex object).

    AUTO (default): the one object centre where the surface is star-shaped
    around it, LOCAL otherwise. LOCAL: every triangle uses its own
    mid-thickness centre (see :mod:`deformable_sim.local_centres`), which
    reduces to the object centre on a sphere. ABSOLUTE: |V_t| with the one
    centre. REJECT: raise.
    """

    AUTO = 'auto'
    LOCAL = 'local'
    REJECT = 'reject'
    ABSOLUTE = 'absolute'


@dataclass(frozen=True)
class Material:
    """Material and scene constants.

    Attributes:
        mass_kg: total mass M [kg].
        surface_modulus_pa: surface (membrane) Young's modulus E_surface [N/m^2]
            for Van Gelder spring stiffness.
        inner_modulus_pa: inner-volume elasticity E_inner [N/m^2] for eq. 3.
        mass_damping_per_s: Rayleigh mass-proportional damping alpha [1/s]
            (nodal damping force -alpha m_i v_i).
        stiffness_damping_s: Rayleigh stiffness-proportional damping beta [s]
            (spring damping along each spring, beta k_e, and beta K_i on the
            inner springs).
        gravity_m_s2: gravity vector [m/s^2], shape (3,).
        bulk_modulus_pa: bulk modulus K_b [Pa] of a volume-preservation term
            beyond the paper: energy K_b (V - V0)^2 / (2 V0), i.e. a uniform
            pressure -K_b (V - V0) / V0 on the surface. 0 (the paper's model)
            turns it off; tissue is nearly incompressible (K_b of several
            E_inner).
    """

    mass_kg: float = 0.05
    surface_modulus_pa: float = 1.0
    inner_modulus_pa: float = 10.0
    mass_damping_per_s: float = 4.0
    stiffness_damping_s: float = 0.002
    gravity_m_s2: tuple = (0.0, 0.0, -9.81)
    bulk_modulus_pa: float = 0.0

    def __post_init__(self):
        check_real('mass_kg', self.mass_kg, lo=0.0, lo_open=True)
        check_real('surface_modulus_pa', self.surface_modulus_pa, lo=0.0)
        check_real('inner_modulus_pa', self.inner_modulus_pa, lo=0.0)
        check_real('mass_damping_per_s', self.mass_damping_per_s, lo=0.0)
        check_real('stiffness_damping_s', self.stiffness_damping_s, lo=0.0)
        check_real('bulk_modulus_pa', self.bulk_modulus_pa, lo=0.0)
        g = np.asarray(self.gravity_m_s2, dtype=np.float64)
        if g.shape != (3,) or not np.all(np.isfinite(g)):
            raise ValueError(f'gravity_m_s2 must be 3 finite numbers, got {self.gravity_m_s2!r}')
        object.__setattr__(self, 'gravity_m_s2', tuple(float(x) for x in g))

    @classmethod
    def paper(cls, **overrides) -> 'Material':
        """The paper's parameters: 50 g, E_surface 1 N/m^2, E_inner 10 N/m^2."""
        return replace(cls(), **overrides)

    @classmethod
    def tissue(cls, **overrides) -> 'Material':
        """A stiff tissue-like set: 200 g, E_surface 500 N/m^2, E_inner 3 kPa."""
        base = cls(mass_kg=0.2, surface_modulus_pa=500.0, inner_modulus_pa=3000.0,
                   mass_damping_per_s=6.0, stiffness_damping_s=0.001)
        return replace(base, **overrides)

    def with_gravity(self, on: bool) -> 'Material':
        """A copy with gravity set to -9.81 z (on) or zero (off)."""
        return replace(self, gravity_m_s2=(0.0, 0.0, -9.81) if on else (0.0, 0.0, 0.0))


def tetra_volumes(vertices: np.ndarray, faces: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """Signed volume [m^3] of each centre-triangle tetrahedron, shape (F,).

    centre: one centre (3,) or one per triangle (F, 3).
    """
    a = vertices[faces[:, 0]] - centre
    b = vertices[faces[:, 1]] - centre
    c = vertices[faces[:, 2]] - centre
    return np.einsum('ij,ij->i', a, np.cross(b, c)) / 6.0


def surface_spring_stiffness(vertices: np.ndarray, faces: np.ndarray, edges: np.ndarray,
                             modulus_pa: float) -> np.ndarray:
    """Van Gelder (1998) edge stiffness k_e = E sum_{T adj e} area(T) / |e|^2 [N/m], shape (E,)."""
    area = 0.5 * np.linalg.norm(np.cross(vertices[faces[:, 1]] - vertices[faces[:, 0]],
                                         vertices[faces[:, 2]] - vertices[faces[:, 0]]), axis=1)
    directed = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    directed.sort(axis=1)
    n = vertices.shape[0]
    key_all = directed[:, 0] * n + directed[:, 1]
    key_edges = edges[:, 0] * n + edges[:, 1]
    idx = np.searchsorted(key_edges, key_all)
    area_sum = np.bincount(idx, weights=np.tile(area, 3), minlength=edges.shape[0])
    length2 = np.sum((vertices[edges[:, 1]] - vertices[edges[:, 0]]) ** 2, axis=1)
    return modulus_pa * area_sum / length2


def estimate_properties(vertices: np.ndarray, faces: np.ndarray, *, centre: np.ndarray,
                        scheme: Scheme | str, total_mass_kg: float, inner_modulus_pa: float,
                        centre_mode: CentreMode | str = CentreMode.AUTO
                        ) -> tuple[np.ndarray, np.ndarray]:
    """Nodal masses and inner-spring stiffness (METHOD.md eq. 1-3).

    Args:
        vertices: rest positions [m], shape (N, 3).
        faces: outward triangles, shape (F, 3).
        centre: object centre c [m], shape (3,).
        scheme: A, B, C, C_BARYCENTRIC or C_RIGID.
        total_mass_kg: M [kg].
        inner_modulus_pa: E_inner [N/m^2].
        centre_mode: handling of negative tetrahedra (non-star-shaped surfaces).

    Returns:
        (mass [kg] shape (N,), inner_stiffness [N/m] shape (N,)); masses sum to M.
    """
    scheme = Scheme.parse(scheme)
    centre_mode = CentreMode(centre_mode)
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    c = np.asarray(centre, dtype=np.float64)
    n = v.shape[0]
    vt = tetra_volumes(v, f, c)
    star = bool(np.all(vt > 0))
    if centre_mode is CentreMode.LOCAL or (centre_mode is CentreMode.AUTO and not star):
        return _estimate_local(v, f, scheme, total_mass_kg, inner_modulus_pa)
    if not star:
        if centre_mode is CentreMode.REJECT:
            raise MeshError(f'{int(np.sum(vt <= 0))} of {f.shape[0]} centre-triangle tetrahedra '
                            'have non-positive volume: the surface is not star-shaped around the '
                            'centre; move the centre or use centre_mode="local".')
        vt = np.abs(vt)
    dist = np.linalg.norm(v - c, axis=1)
    if np.any(dist <= 0):
        raise MeshError('a node coincides with the centre; move the centre.')
    return _distribute(f, vt, dist[f], scheme, n, total_mass_kg, inner_modulus_pa)


def _distribute(f, vt, lf, scheme, n, total_mass_kg, inner_modulus_pa):
    """Eq. 1-3 from tetrahedron volumes vt (F,) and node-centre distances lf (F, 3).

    lf[t, k] is L_i for node i = f[t, k] measured from triangle t's centre (one object
    centre for the paper's method, a centre per triangle for CentreMode.LOCAL).
    """
    vtot = vt.sum()
    if scheme is Scheme.A:
        mass = np.full(n, total_mass_kg / n)
    elif scheme is Scheme.C_BARYCENTRIC:
        mass = np.bincount(f.reshape(-1), weights=np.repeat(vt / 3.0, 3), minlength=n)
        mass *= total_mass_kg / vtot
    else:
        lt = lf.sum(axis=1, keepdims=True)             # L_t
        coeff = (lt - lf) / (2.0 * lt)                 # C_i^t, rows sum to 1
        mass = np.bincount(f.reshape(-1), weights=(coeff * vt[:, None]).reshape(-1), minlength=n)
        mass *= total_mass_kg / vtot
    k_irregular = inner_modulus_pa * np.bincount(
        f.reshape(-1), weights=(vt[:, None] / lf ** 2).reshape(-1), minlength=n)
    if scheme in (Scheme.A, Scheme.B):
        # Same total inner stiffness as eq. 3, spread evenly.
        return mass, np.full(n, k_irregular.mean())
    if scheme is Scheme.C_RIGID:
        return mass, rigid_gravity_stiffness(mass, float(k_irregular.sum()))
    return mass, k_irregular


def rigid_gravity_stiffness(mass: np.ndarray, total_stiffness_n_per_m: float) -> np.ndarray:
    """Inner stiffness K_i [N/m], (N,), under which gravity moves the body rigidly.

    Scheme C_RIGID: ``K_i = m_i K / M`` with ``M = sum m_i`` and ``K`` the total
    stiffness eq. 3 gives (``total_stiffness_n_per_m``).

    Derivation. Node i feels gravity m_i g, its inner spring -K_i (x_i - X_i)
    (zero rest length, anchor X_i), the surface springs and the Rayleigh damping
    -alpha m_i v_i - beta K_i v_i. Try a rigid translation x_i(t) = X_i + u(t):
    every surface spring keeps its length, so it pulls nothing, and node i's
    equation divided by m_i reads

        u'' = g - (K_i / m_i) (u + beta u') - alpha u'.

    One u(t) solves all N equations exactly when K_i / m_i is the same number
    1 / r at every node; then the body translates rigidly at every instant (the
    transient too, not only the equilibrium u = r g), and its volume never
    changes. Conversely, if the ratios differ, the equilibrium sags
    u_i = (m_i / K_i) g differ from node to node, the surface springs stretch
    and the volume changes: uniform m/K is necessary and sufficient (for
    isotropic inner springs on fixed anchors). With eq. 1-2's masses kept, the
    stiffness is therefore fixed up to the one number r: K_i = m_i / r.

    On a star-shaped surface around the centre c with every L_i = R (a sphere),
    eq. 1-2 give m_i = (M / V) sum_t V_t / 3 and eq. 3 gives
    K_i = (E / R^2) sum_t V_t, so m_i / K_i = M R^2 / (3 V E) = M / K_eq3 with
    K_eq3 = sum_i K_i = 3 V E / R^2 (each tetrahedron counted by its three
    nodes): the paper's C already has uniform m/K, and r = M / K_eq3 reproduces
    it exactly. Off the sphere (and with per-triangle centres, whose L_i^t vary
    from triangle to triangle) eq. 3's m_i / K_i varies (max/min 16x on the
    coarse SOFA liver, 205x on the smooth one; 7x and 20x between the 5th and 95th
    percentiles) and gravity changes the volume by 0.4-0.9 %. This scheme keeps
    eq. 3's total K_eq3 (so the gravity sag g M / K_eq3 is that of schemes A and
    B) and distributes it in proportion to eq. 1-2's masses instead of eq. 3's
    per-node sums.

    The price is the local response: eq. 3 gives K_i ~ E A_i / L_i (a thin region
    is stiff), mass-proportional stiffness K_i ~ m_i ~ A_i L_i (a thin region is
    soft). Both cannot hold off the sphere: exact rigid gravity forces K ~ m. On
    the livers a 0.5 N press on the top is 1.8-2.9x deeper than with C and changes
    the volume 3x more; on the armadillo, whose top is a thin ear, it is 4x deeper
    (44 mm) and the ear folds into the body (volume +126 %): use C where local
    presses on thin parts matter more than gravity (``python -m benchmarks
    schemes`` reports both).

    Args:
        mass: nodal masses m_i [kg], (N,), all > 0.
        total_stiffness_n_per_m: K [N/m] > 0, the sum the K_i must have.
    """
    mass = np.asarray(mass, dtype=np.float64)
    return mass * (float(total_stiffness_n_per_m) / float(mass.sum()))


def _estimate_local(v, f, scheme, total_mass_kg, inner_modulus_pa):
    """Eq. 1-3 with a mid-thickness centre per triangle (non-star-shaped surfaces)."""
    from .local_centres import local_centres
    centres, _ = local_centres(v, f)
    vt = tetra_volumes(v, f, centres)
    lf = np.linalg.norm(v[f] - centres[:, None, :], axis=2)          # L_i^t, (F, 3)
    return _distribute(f, vt, lf, scheme, v.shape[0], total_mass_kg, inner_modulus_pa)


def _volume_gradient(q: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """dV/dx_i of the eq. 4 volume [m^2], shape (N, 3)."""
    a, b, c = q[tri[:, 0]], q[tri[:, 1]], q[tri[:, 2]]
    g = np.zeros_like(q)
    np.add.at(g, tri[:, 0], np.cross(b, c))
    np.add.at(g, tri[:, 1], np.cross(c, a))
    np.add.at(g, tri[:, 2], np.cross(a, b))
    return g / 6.0


@dataclass
class Model:
    """Topology and properties of one soft body; built once, read by integrators.

    Attributes (N nodes, S surface springs, F triangles):
        particle_count: N.
        particle_rest_q: rest positions [m], (N, 3).
        particle_mass: nodal mass m_i [kg], (N,).
        particle_inv_mass: 1/m_i, 0 for fixed nodes [1/kg], (N,).
        particle_fixed: nodes held at their rest position, (N,) bool.
        spring_indices: node pairs i < j, (S, 2) int64.
        spring_rest_length: [m], (S,).
        spring_stiffness: Van Gelder k_e [N/m], (S,).
        inner_anchor: inner-spring anchors X_i [m], (N, 3).
        inner_stiffness: K_i [N/m], (N,).
        mass_damping_per_s: alpha [1/s].
        stiffness_damping_s: beta [s].
        gravity: [m/s^2], (3,).
        tri_indices: outward triangles, (F, 3) int64.
        centre: object centre [m], (3,).
        rest_volume: eq. 4 volume at rest [m^3].
        scheme, material: what the properties were estimated with.
        mesh: the validated rest mesh.
    """

    particle_count: int
    particle_rest_q: np.ndarray
    particle_mass: np.ndarray
    particle_inv_mass: np.ndarray
    particle_fixed: np.ndarray
    spring_indices: np.ndarray
    spring_rest_length: np.ndarray
    spring_stiffness: np.ndarray
    inner_anchor: np.ndarray
    inner_stiffness: np.ndarray
    mass_damping_per_s: float
    stiffness_damping_s: float
    gravity: np.ndarray
    tri_indices: np.ndarray
    centre: np.ndarray
    rest_volume: float
    scheme: Scheme
    material: Material
    mesh: SurfaceMesh
    negative_tetra_count: int = 0
    volume_stiffness: float = 0.0

    @property
    def has_volume_term(self) -> bool:
        return self.volume_stiffness > 0.0

    @property
    def spring_count(self) -> int:
        return int(self.spring_indices.shape[0])

    @property
    def has_gravity(self) -> bool:
        return bool(np.any(self.gravity != 0.0))

    def state(self) -> 'State':
        """A State at rest (positions = rest positions, zero velocity)."""
        return State(self.particle_rest_q.copy(), np.zeros_like(self.particle_rest_q))

    def control(self) -> 'Control':
        """A Control with no external force, sized for this model."""
        return Control(np.zeros_like(self.particle_rest_q))

    def node_stiffness_bound(self) -> np.ndarray:
        """Gershgorin bound on each node's stiffness [N/m], (N,): K_i + 2 sum of adjacent k_e."""
        bound = self.inner_stiffness.copy()
        np.add.at(bound, self.spring_indices[:, 0], 2.0 * self.spring_stiffness)
        np.add.at(bound, self.spring_indices[:, 1], 2.0 * self.spring_stiffness)
        return bound

    def max_angular_frequency(self) -> float:
        """Upper bound on the highest natural angular frequency [rad/s] of the free nodes.

        The volume term adds its rank-one mode kappa g^T M^-1 g (at rest).
        """
        free = ~self.particle_fixed
        if not free.any():
            return 0.0
        w2 = float(np.max(self.node_stiffness_bound()[free] / self.particle_mass[free]))
        if self.volume_stiffness > 0:
            g = _volume_gradient(self.particle_rest_q, self.tri_indices)
            w2 += self.volume_stiffness * float(np.sum(np.sum(g[free] ** 2, axis=1)
                                                       / self.particle_mass[free]))
        return float(np.sqrt(w2))

    def stable_dt_explicit(self) -> float:
        """Largest stable step [s] of semi-implicit Euler (2/omega_max, damping included)."""
        w = self.max_angular_frequency()
        if w == 0.0:
            return np.inf
        # Damping shrinks the region: h < 2 / (w (sqrt(1 + z^2) + z)) with
        # z the damping ratio of the fastest mode (Rayleigh: alpha/(2w) + beta w/2).
        z = self.mass_damping_per_s / (2 * w) + self.stiffness_damping_s * w / 2
        return float(2.0 / (w * (np.sqrt(1 + z * z) + z)))

    def volume(self, q: np.ndarray) -> float:
        """Eq. 4 volume [m^3] of positions q (N, 3)."""
        from .volume import volume_kernel
        return float(volume_kernel(q, self.tri_indices))

    def energy(self, state: 'State') -> dict:
        """Kinetic, surface-spring, inner-spring and gravity energy [J] of a state."""
        q, qd = state.particle_q, state.particle_qd
        ke = 0.5 * float(np.sum(self.particle_mass[:, None] * qd * qd))
        i, j = self.spring_indices[:, 0], self.spring_indices[:, 1]
        stretch = np.linalg.norm(q[j] - q[i], axis=1) - self.spring_rest_length
        pe_s = 0.5 * float(np.sum(self.spring_stiffness * stretch ** 2))
        pe_in = 0.5 * float(np.sum(self.inner_stiffness[:, None] * (q - self.inner_anchor) ** 2))
        pe_g = -float(np.sum(self.particle_mass[:, None] * (q - self.particle_rest_q)
                             * self.gravity[None, :]))
        pe_v = 0.5 * self.volume_stiffness * (self.volume(q) - self.rest_volume) ** 2
        return {'kinetic': ke, 'surface': pe_s, 'inner': pe_in, 'gravity': pe_g,
                'volume': pe_v, 'total': ke + pe_s + pe_in + pe_g + pe_v}


@dataclass
class State:
    """Per-step state of one body.

    Attributes:
        particle_q: positions [m], (N, 3) float64, C-contiguous.
        particle_qd: velocities [m/s], (N, 3) float64.
        time: simulated time [s].
        step_count: steps taken.
    """

    particle_q: np.ndarray
    particle_qd: np.ndarray
    time: float = 0.0
    step_count: int = 0

    def copy(self) -> 'State':
        return State(self.particle_q.copy(), self.particle_qd.copy(), self.time, self.step_count)

    def assign(self, other: 'State') -> None:
        """Copy ``other`` into this state without allocating."""
        np.copyto(self.particle_q, other.particle_q)
        np.copyto(self.particle_qd, other.particle_qd)
        self.time = other.time
        self.step_count = other.step_count


@dataclass
class Control:
    """External input for one step.

    Attributes:
        particle_f: external nodal forces [N], (N, 3); only rows listed in
            ``active`` are read when ``active`` is given.
        active: indices of nodes with a non-zero external force, (K,) int64, or
            None for "scan all rows". An empty array means no external force,
            and the integrator skips the term entirely.
        attach_nodes: nodes tied to moving targets by zero-rest-length springs
            (tool contact), (A,) int64; the integrators treat these springs
            like the inner springs (implicitly in ImplicitEuler, inside the
            substep bound in SemiImplicitEuler).
        attach_target: target positions [m], (A, 3).
        attach_stiffness: spring stiffness [N/m], (A,).
        contact_nodes: the triangle of each point contact (penalty contact), (C, 3)
            int64. Contact c ties its contact point ``x_c = sum_k w_k x_k`` (w =
            ``contact_weight[c]``, barycentric) to a target t_c by a zero-rest-length
            spring of stiffness k_n along its normal n_c and k_t across it: node
            ``contact_nodes[c, k]`` feels ``w_k F_c``, ``F_c = hold_c + k_t (t_c - x_c)
            + (k_n - k_t) n_c n_c . (t_c - x_c)``, at the configuration the step solves
            for. The force is linear in the positions; its stiffness
            ``(w w^T) (x) (k_t I + (k_n - k_t) n n^T)`` (rank one in the nodes per
            contact; only along the normal with k_t = 0) is in the implicit integrators'
            matrix, and only those that list it (``Integrator.point_contacts``) take such
            a control.
        contact_weight: barycentric weights w, (C, 3).
        contact_normal: unit outward normals n [1], (C, 3).
        contact_stiffness: k_n, the penalty along the normal [N/m], (C,).
        contact_tangential_stiffness: k_t, across the normal [N/m], (C,) (0: frictionless).
        contact_target: t_c [m], (C, 3): the contact point pushed out of the tool.
        contact_hold: a force [N] on each contact point fixed for the step, (C, 3).
        contact_active_stiffness, contact_active_tangential_stiffness: k_n and k_t of the
            contacts that count, 0 for the others, (C,), (C,): the force and the matrix
            read them; the integrators write them
            (:func:`~deformable_sim.kernels.contacts_activate`), k_n and k_t until then.

    A point contact is one-sided: it counts from the step's start (each explicit
    substep's) only where it presses, n . (t_c - x_c) < 0; within an implicit step, one
    that a Newton iterate brings into the tool counts from then on (the set only grows
    within a step). A contact that does not count gives the hold alone. So a contact set
    on a triangle near the tool, not yet touching, holds nothing back until the step
    brings it in, and a contact the tool leaves is not pulled after it.
    """

    particle_f: np.ndarray
    active: np.ndarray | None = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    attach_nodes: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    attach_target: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    attach_stiffness: np.ndarray = field(default_factory=lambda: np.zeros(0))
    contact_nodes: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), dtype=np.int64))
    contact_weight: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    contact_normal: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    contact_stiffness: np.ndarray = field(default_factory=lambda: np.zeros(0))
    contact_tangential_stiffness: np.ndarray = field(default_factory=lambda: np.zeros(0))
    contact_target: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    contact_hold: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    contact_active_stiffness: np.ndarray = field(default_factory=lambda: np.zeros(0))
    contact_active_tangential_stiffness: np.ndarray = field(
        default_factory=lambda: np.zeros(0))

    def set_attachments(self, nodes, targets, stiffness) -> None:
        """Replace the attachment springs: nodes (A,), targets [m] (A, 3), stiffness [N/m] (A,)."""
        nodes = np.ascontiguousarray(np.atleast_1d(nodes), dtype=np.int64)
        targets = np.ascontiguousarray(np.asarray(targets, dtype=np.float64).reshape(-1, 3))
        # A writable copy, not the read-only broadcast view: numba compiles every kernel
        # once per array type, and read-only is a type of its own.
        k = np.array(np.broadcast_to(np.asarray(stiffness, dtype=np.float64), nodes.shape))
        if targets.shape[0] != nodes.shape[0]:
            raise ValueError(f'targets must have shape ({nodes.shape[0]}, 3), got {targets.shape}')
        if not (np.all(np.isfinite(targets)) and np.all(np.isfinite(k)) and np.all(k >= 0)):
            raise ValueError('attachment targets and stiffness must be finite, stiffness >= 0')
        if nodes.size and (nodes.min() < 0 or nodes.max() >= self.particle_f.shape[0]):
            raise ValueError('attachment node index out of range '
                             f'[0, {self.particle_f.shape[0] - 1}]')
        self.attach_nodes, self.attach_target, self.attach_stiffness = nodes, targets, k

    def clear_attachments(self) -> None:
        """Remove every attachment spring and every point contact (all a tool attaches)."""
        self.clear_springs()
        self.clear_contacts()

    def clear_springs(self) -> None:
        """Remove every attachment spring (the point contacts stay)."""
        if self.attach_nodes.shape[0]:
            self.attach_nodes = np.zeros(0, dtype=np.int64)
            self.attach_target = np.zeros((0, 3))
            self.attach_stiffness = np.zeros(0)

    def set_contacts(self, nodes, weights, normals, stiffness, targets, hold=None,
                     tangential_stiffness=0.0) -> None:
        """Replace the point contacts (see the class docstring): nodes (C, 3) int, weights
        (C, 3), unit normals (C, 3), stiffness k_n [N/m] (C,) or a scalar, targets [m]
        (C, 3), hold [N] (C, 3) or None (none), tangential_stiffness k_t [N/m] (C,) or a
        scalar. A bad argument raises ValueError and leaves the contacts as they were.
        """
        nodes = np.ascontiguousarray(np.asarray(nodes, dtype=np.int64).reshape(-1, 3))
        c = nodes.shape[0]

        def rows(name, value, shape):
            a = np.array(np.broadcast_to(np.asarray(value, dtype=np.float64), shape)) \
                if np.ndim(value) == 0 else np.array(value, dtype=np.float64)
            if a.shape != shape:
                raise ValueError(f'contact {name} must have shape {shape}, got {a.shape}')
            if not np.all(np.isfinite(a)):
                raise ValueError(f'contact {name} must be finite')
            return a

        weights = rows('weights', weights, (c, 3))
        normals = rows('normals', normals, (c, 3))
        k = rows('stiffness', stiffness, (c,))
        k_t = rows('tangential_stiffness', tangential_stiffness, (c,))
        targets = rows('targets', targets, (c, 3))
        hold = np.zeros((c, 3)) if hold is None else rows('hold', hold, (c, 3))
        if np.any(k < 0) or np.any(k_t < 0):
            raise ValueError('contact stiffness must be >= 0')
        if nodes.size and (nodes.min() < 0 or nodes.max() >= self.particle_f.shape[0]):
            raise ValueError('contact node index out of range '
                             f'[0, {self.particle_f.shape[0] - 1}]')
        if c and not np.allclose(np.einsum('ij,ij->i', normals, normals), 1.0, atol=1e-9):
            raise ValueError('contact normals must be unit vectors')
        self.contact_nodes, self.contact_weight, self.contact_normal = nodes, weights, normals
        self.contact_stiffness, self.contact_tangential_stiffness = k, k_t
        self.contact_target, self.contact_hold = targets, hold
        self.contact_active_stiffness = k.copy()
        self.contact_active_tangential_stiffness = k_t.copy()

    def clear_contacts(self) -> None:
        """Remove every point contact."""
        if self.contact_nodes.shape[0]:
            self.contact_nodes = np.zeros((0, 3), dtype=np.int64)
            self.contact_weight = np.zeros((0, 3))
            self.contact_normal = np.zeros((0, 3))
            self.contact_stiffness = np.zeros(0)
            self.contact_tangential_stiffness = np.zeros(0)
            self.contact_target = np.zeros((0, 3))
            self.contact_hold = np.zeros((0, 3))
            self.contact_active_stiffness = np.zeros(0)
            self.contact_active_tangential_stiffness = np.zeros(0)

    def contact_forces(self, q: np.ndarray) -> np.ndarray:
        """Each point contact's total force on the body [N], (C, 3), at positions q [m]
        (N, 3): ``hold + k_t (t - x_c) + (k_n - k_t) n n . (t - x_c)`` with the k_n, k_t
        of the contacts that count (the last step's; ``hold`` alone for the others): the
        integrators' own formula (:func:`~deformable_sim.kernels.contact_force`).
        """
        out = np.zeros((self.contact_nodes.shape[0], 3))
        contact_point_forces(np.ascontiguousarray(q, dtype=np.float64), self.contact_nodes,
                             self.contact_weight, self.contact_normal,
                             self.contact_active_stiffness,
                             self.contact_active_tangential_stiffness, self.contact_target,
                             self.contact_hold, out)
        return out

    def set_force(self, node: int | Sequence[int] | np.ndarray, force_n) -> None:
        """Set the external force [N] on one node or several (replaces earlier forces)."""
        self.clear()
        self.add_force(node, force_n)

    def add_force(self, node, force_n) -> None:
        """Add a force [N], shape (3,) or (K, 3), to node(s)."""
        nodes = np.atleast_1d(np.asarray(node, dtype=np.int64))
        f = np.asarray(force_n, dtype=np.float64)
        if f.shape == (3,):
            f = np.broadcast_to(f, (nodes.shape[0], 3))
        if f.shape != (nodes.shape[0], 3):
            raise ValueError(f'force_n must have shape (3,) or ({nodes.shape[0]}, 3), '
                             f'got {f.shape}')
        if not np.all(np.isfinite(f)):
            raise ValueError('force_n must be finite')
        if nodes.size and (nodes.min() < 0 or nodes.max() >= self.particle_f.shape[0]):
            raise ValueError(f'node index out of range [0, {self.particle_f.shape[0] - 1}]')
        np.add.at(self.particle_f, nodes, f)
        current = self.active if self.active is not None else np.zeros(0, dtype=np.int64)
        self.active = np.union1d(current, nodes).astype(np.int64)

    def clear(self) -> None:
        """Remove every external force."""
        if self.active is None:
            self.particle_f[:] = 0.0
        else:
            self.particle_f[self.active] = 0.0
        self.active = np.zeros(0, dtype=np.int64)

    @property
    def empty(self) -> bool:
        return self.active is not None and self.active.shape[0] == 0


def build_model(mesh: SurfaceMesh, *, scheme: Scheme | str = Scheme.C,
                material: Material | None = None, centre: Sequence[float] | None = None,
                fixed_nodes: Sequence[int] | np.ndarray | None = None,
                centre_mode: CentreMode | str = CentreMode.AUTO) -> Model:
    """Build a Model from a validated mesh.

    Args:
        mesh: the rest surface (from :func:`deformable_sim.mesh.load_mesh` or a
            shape generator).
        scheme: property-estimation scheme (A, B, C, C_BARYCENTRIC, C_RIGID).
        material: material constants; default :meth:`Material.paper`.
        centre: object centre c [m]; default the volume centroid.
        fixed_nodes: node indices (or a boolean mask of length N) held still.
        centre_mode: handling of non-star-shaped surfaces (see CentreMode).

    Returns:
        The Model.
    """
    if not isinstance(mesh, SurfaceMesh):
        raise TypeError(f'mesh must be a SurfaceMesh (use load_mesh or validate_surface), '
                        f'got {type(mesh).__name__}')
    scheme = Scheme.parse(scheme)
    material = Material.paper() if material is None else material
    if not isinstance(material, Material):
        raise TypeError(f'material must be a Material, got {type(material).__name__}')
    centre_mode = CentreMode(centre_mode)
    v = mesh.vertices
    f = mesh.faces
    n = v.shape[0]
    if centre is None:
        c = mesh.centroid()
    else:
        c = np.asarray(centre, dtype=np.float64)
        if c.shape != (3,) or not np.all(np.isfinite(c)):
            raise ValueError(f'centre must be 3 finite numbers [m], got {centre!r}')
    check_centre(v, f, c, name=mesh.name)
    vt = tetra_volumes(v, f, c)
    negative = int(np.sum(vt <= 0))
    if negative and centre_mode in (CentreMode.ABSOLUTE, CentreMode.AUTO):
        how = ('eq. 1-3 use |V_t|' if centre_mode is CentreMode.ABSOLUTE else
               'eq. 1-3 use a mid-thickness centre per triangle')
        warnings.warn(f'{mesh.name}: {negative} of {f.shape[0]} centre-triangle tetrahedra are '
                      f'inverted (surface not star-shaped around the centre); {how}.',
                      stacklevel=2)
    mass, inner = estimate_properties(v, f, centre=c, scheme=scheme,
                                      total_mass_kg=material.mass_kg,
                                      inner_modulus_pa=material.inner_modulus_pa,
                                      centre_mode=centre_mode)
    edges = unique_edges(f)
    rest_length = np.linalg.norm(v[edges[:, 1]] - v[edges[:, 0]], axis=1)
    if np.any(rest_length <= 0):
        raise MeshError(f'{mesh.name}: zero-length springs; validate the mesh first.')
    k_s = surface_spring_stiffness(v, f, edges, material.surface_modulus_pa)
    fixed = np.zeros(n, dtype=bool)
    if fixed_nodes is not None:
        fn = np.asarray(fixed_nodes)
        if fn.dtype == bool:
            if fn.shape != (n,):
                raise ValueError(f'fixed_nodes mask must have length {n}, got {fn.shape}')
            fixed = fn.copy()
        else:
            fn = fn.astype(np.int64).reshape(-1)
            if fn.size and (fn.min() < 0 or fn.max() >= n):
                raise ValueError(f'fixed_nodes indices must be in [0, {n - 1}]')
            fixed[fn] = True
    inv_mass = np.where(fixed, 0.0, 1.0 / mass)
    rest_volume = mesh_volume(v, f)
    return Model(
        particle_count=n,
        particle_rest_q=np.ascontiguousarray(v, dtype=np.float64),
        particle_mass=mass,
        particle_inv_mass=inv_mass,
        particle_fixed=fixed,
        spring_indices=np.ascontiguousarray(edges, dtype=np.int64),
        spring_rest_length=rest_length,
        spring_stiffness=k_s,
        inner_anchor=np.ascontiguousarray(v, dtype=np.float64).copy(),
        inner_stiffness=inner,
        mass_damping_per_s=float(material.mass_damping_per_s),
        stiffness_damping_s=float(material.stiffness_damping_s),
        gravity=np.asarray(material.gravity_m_s2, dtype=np.float64),
        tri_indices=np.ascontiguousarray(f, dtype=np.int64),
        centre=c,
        rest_volume=rest_volume,
        volume_stiffness=material.bulk_modulus_pa / rest_volume,
        scheme=scheme,
        material=material,
        mesh=mesh,
        negative_tetra_count=negative,
    )
