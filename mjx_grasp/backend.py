"""Physics backends of the env: MJX's JAX implementation and MJX's warp implementation (MuJoCo Warp).

Both step a sub-batch of ``b`` scenes of one object and expose the same five operations, so ``env.py`` does not
branch on the backend:

- ``forward(d)``: kinematics, contacts and constraint forces of one freshly placed scene (``mjx.forward``; the
  env vmaps it over the sub-batch);
- ``steps(d, n)``: ``n`` physics steps; returns the data and ``[b]`` bool "this scene's step was not exact"
  (a pair that may touch was culled, or a contact or constraint buffer overflowed);
- ``select(mask, old, new)``: per-scene rollback (``where(mask, old, new)``) of the scene state (on warp a
  rolled-back scene reports zero link forces: warp keeps no per-scene copy of its contacts);
- ``link_forces(d, geom_link, palm_rot)``: the object's force on each sensing link, ``[b, 9, 3]`` N, palm frame;
- ``model`` / ``template``: the device model and one scene's initial data.

The warp implementation keeps one contact buffer for the whole sub-batch (``naconmax`` contacts, each tagged with
its world) and a per-scene constraint buffer of ``njmax`` rows; it only creates contacts for pairs that touch
and solves only the rows that exist (MJX-JAX solves every pair's slots). Its buffers are sized from
``WarpSizes`` and checked after every physics step through MuJoCo Warp's per-world overflow bits.
"""

from __future__ import annotations

from mjx_grasp import mjx_import  # noqa: F401, I001  (first: imports mujoco.mjx without its warp lines)
import contextlib
import dataclasses
import io
import os
from typing import Any

import jax
import jax.numpy as jnp
import mujoco
from mujoco import mjx

from mjx_grasp import broadphase
from mjx_grasp import contacts as contacts_lib

IMPLS = ("jax", "warp")


# Constraint rows a scene (WarpSizes.rows): DEFAULT_WARP_ROWS unless the object's full-torque closings were
# measured to need more. The tape's wedges make up to 44 contacts (176 rows) in its first 1.4 s of closing, so
# 160 rows overflowed in 11 of its 150 test episodes (docs/physics.md, "Outcomes against C MuJoCo").
DEFAULT_WARP_ROWS = 160
VALIDATED_WARP_ROWS: dict[str, int] = {"tape": 320}


@dataclasses.dataclass(frozen=True)
class WarpSizes:
    """Buffer sizes of the warp backend, per scene. Overflow of either is flagged, never silent."""

    # Slots a scene in the sub-batch's shared buffer (b * contacts). MuJoCo Warp first writes every broad-phase
    # candidate pair into a buffer of this size, then the contacts: 0 takes the scene's pair count, which no
    # candidate list can exceed (a pair making several contacts while most others are candidates is flagged).
    contacts: int = 0
    # Constraint rows a scene: 4 a contact (pyramidal, condim 3), plus equality and limit rows. Settled grasps use
    # 17-39 (issue 17's MuJoCo Warp measurement), closings up to 176 (the tape's). 0 takes the object's
    # VALIDATED_WARP_ROWS (DEFAULT_WARP_ROWS if none).
    rows: int = 0

    def validate(self) -> None:
        if self.contacts < 0 or self.rows < 0:
            raise ValueError(f"warp sizes need contacts >= 0 and rows >= 0 (0: the default), got {self}")

    def for_object(self, name: str) -> "WarpSizes":
        """These sizes with ``rows`` 0 replaced by object ``name``'s validated row count."""
        return dataclasses.replace(self, rows=self.rows or VALIDATED_WARP_ROWS.get(name, DEFAULT_WARP_ROWS))


def check_impl(impl: str) -> None:
    if impl not in IMPLS:
        raise ValueError(f"unknown physics implementation {impl!r}: expected one of {IMPLS}")
    if impl == "warp" and not warp_available():
        from mjx_grasp.mjx_import import WARP_IMPORT_MESSAGES
        why = "; ".join(WARP_IMPORT_MESSAGES) or "warp not importable"
        raise ValueError(f"impl='warp' needs warp-lang (pip install -e '.[warp]'): {why}")


def warp_available() -> bool:
    try:
        import warp  # noqa: F401
    except (ImportError, RuntimeError):
        return False
    return True


def make(mj_model: mujoco.MjModel, batch: int, impl: str = "jax", sizes: WarpSizes = WarpSizes()):
    """The backend of one object's scene for a sub-batch of ``batch`` scenes."""
    check_impl(impl)
    return JaxBackend(mj_model) if impl == "jax" else WarpBackend(mj_model, batch, sizes)


def _where(mask: jax.Array, old: jax.Array, new: jax.Array) -> jax.Array:
    m = mask.reshape(mask.shape + (1,) * (new.ndim - 1))
    return jnp.where(m, old, new)


class JaxBackend:
    """MJX's JAX implementation, with the segment-aware broad phase where the scene asks for one."""

    impl = "jax"

    def __init__(self, mj_model: mujoco.MjModel):
        self.mj_model = mj_model
        self.model = mjx.put_model(mj_model)
        self.template = mjx.make_data(self.model)
        self.culled = broadphase.max_pairs(mj_model) >= 0

    def forward(self, d: mjx.Data) -> mjx.Data:
        return broadphase.forward(self.model, d)

    def steps(self, d: mjx.Data, n: int, dof_armature: jax.Array | None = None) -> tuple[mjx.Data, jax.Array]:
        """``dof_armature``: a per-scene ``[b, nv]`` armature instead of the model's (env.py's held object)."""
        if dof_armature is None:
            step = lambda x: jax.vmap(broadphase.step, in_axes=(None, 0))(self.model, x)
        else:
            step = lambda x: jax.vmap(lambda a, y: broadphase.step(self.model.replace(dof_armature=a), y))(
                dof_armature, x)
        over = jnp.zeros(d.qpos.shape[0], bool)
        if not self.culled:
            return jax.lax.fori_loop(0, n, lambda _, x: step(x), d), over
        count = jax.vmap(broadphase.overflow, in_axes=(None, 0))

        def body(_, carry):
            x, over = carry
            x = step(x)
            return x, over | (count(self.model, x) > 0)
        return jax.lax.fori_loop(0, n, body, (d, over))

    def select(self, mask: jax.Array, old: mjx.Data, new: mjx.Data) -> mjx.Data:
        return jax.tree.map(lambda o, x: _where(mask, o, x), old, new)

    def link_forces(self, d: mjx.Data, geom_link: jax.Array, palm_rot: jax.Array) -> jax.Array:
        return jax.vmap(contacts_lib.link_forces, in_axes=(None, 0, None, 0))(self.model, d, geom_link, palm_rot)


@contextlib.contextmanager
def _quiet_fd1():
    """Silence C-level stdout (warp's kernel-cache banner) while warp initialises."""
    try:
        fd = os.dup(1)
    except OSError:
        yield
        return
    with open(os.devnull, "w") as null:
        os.dup2(null.fileno(), 1)
        try:
            yield
        finally:
            os.dup2(fd, 1)
            os.close(fd)


# MuJoCo Warp's overflow bits (its types.OverflowType) that mean a step was not exact: contacts or rows dropped
# (EPA_HORIZON: an overflowing EPA horizon drops that pair's contact). The solver's iteration-limit bits are not
# among them: 2 Newton iterations is the scenes' setting (scene.py), not an error.
_INEXACT_NAMES = ("NEFC", "NJMAX_NNZ", "BROADPHASE", "NARROWPHASE", "CCD", "HFIELD", "NVMAX", "EPA_HORIZON")


def _inexact_bits() -> int:
    from mujoco.mjx.third_party.mujoco_warp._src.types import OverflowType
    bits = 0
    for name in _INEXACT_NAMES:
        bits |= int(getattr(OverflowType, name))
    return bits


class WarpBackend:
    """MJX's warp implementation: contacts and constraint rows only for what touches."""

    impl = "warp"

    def __init__(self, mj_model: mujoco.MjModel, batch: int, sizes: WarpSizes):
        sizes.validate()
        if mj_model.opt.cone != mujoco.mjtCone.mjCONE_PYRAMIDAL:
            # link_forces decodes pyramidal rows (4 a condim-3 contact); an elliptic cone has 3.
            raise ValueError("the warp backend's link forces need SceneConfig(cone='pyramidal')")
        import warp
        from mujoco.mjx.warp import types as mjxw_types
        from mujoco.mjx.warp import ffi as mjxw_ffi
        warp.config.quiet = True
        with _quiet_fd1(), contextlib.redirect_stdout(io.StringIO()):
            warp.init()
        self.mj_model = mj_model
        self.batch = batch
        self.inexact_bits = _inexact_bits()
        self.njmax = sizes.rows or DEFAULT_WARP_ROWS   # a caller without an object name: the default
        self.naconmax = batch * (sizes.contacts or max(mj_model.npair, 1))
        model = mjx.put_model(mj_model, impl="warp")
        # warn_overflow prints from inside kernels on every overflow; the env reads the overflow bits instead.
        self.model = model.replace(opt=model.opt.replace(_impl=model.opt._impl.replace(warn_overflow=0)))
        self.template = mjx.make_data(mj_model, impl="warp", naconmax=self.naconmax, njmax=self.njmax)
        batched = mjxw_types._BATCH_DIM["Data"]  # which Data fields carry a per-scene axis (contacts do not)
        leaves = jax.tree_util.tree_flatten_with_path(self.template)[0]
        self._batched = tuple(batched.get(mjxw_ffi.tree_path_to_attr_str(p), True) for p, _ in leaves)

    def forward(self, d: mjx.Data) -> mjx.Data:
        d = d.tree_replace({"_impl.overflow": jnp.zeros_like(d._impl.overflow)})
        return mjx.forward(self.model, d)

    def steps(self, d: mjx.Data, n: int, dof_armature: jax.Array | None = None) -> tuple[mjx.Data, jax.Array]:
        if dof_armature is not None:
            raise ValueError("a per-scene armature (EnvConfig.hold_object) needs impl='jax'")
        step = jax.vmap(mjx.step, in_axes=(None, 0))
        # The overflow bits are sticky until a reset: clear them so that they describe these n steps only.
        d = d.tree_replace({"_impl.overflow": jnp.zeros_like(d._impl.overflow)})
        d = jax.lax.fori_loop(0, n, lambda _, x: step(self.model, x), d)
        return d, self.inexact(d)

    def inexact(self, d: mjx.Data) -> jax.Array:
        """``[b]`` bool: a contact or row was dropped since the overflow bits were cleared (``forward`` and
        ``steps`` clear them; the candidate-pair and contact counts are checked here too, because the bits for
        those are set only when a step advances time, not by ``forward``)."""
        w = d._impl
        shared = (w.ncollision[0] > self.naconmax) | (w.nacon[0] > self.naconmax)
        return ((w.overflow & self.inexact_bits) != 0) | shared | (w.nefc > self.njmax)

    def select(self, mask: jax.Array, old: mjx.Data, new: mjx.Data) -> mjx.Data:
        """Roll back the per-scene fields. The shared contact buffer stays the new step's, so a rolled-back
        scene's constraint forces are zeroed: its link forces read 0 rather than mixing two states."""
        o_leaves, tdef = jax.tree.flatten(old)
        n_leaves = jax.tree.leaves(new)
        out = [_where(mask, o, x) if b else x for o, x, b in zip(o_leaves, n_leaves, self._batched)]
        d = jax.tree.unflatten(tdef, out)
        return d.tree_replace({"_impl.efc__force": _where(mask, 0.0, d._impl.efc__force)})

    def link_forces(self, d: mjx.Data, geom_link: jax.Array, palm_rot: jax.Array) -> jax.Array:
        """``[b, 9, 3]`` N, palm frame, from the shared contact buffer and each scene's constraint forces."""
        w = d._impl
        c = jnp.arange(w.contact__geom.shape[0])
        addr = w.contact__efc_address[:, 0]                       # first pyramid row of each contact, per scene
        valid = (c < w.nacon[0]) & (addr >= 0) & (w.contact__dim == 3)
        world = jnp.where(valid, w.contact__worldid, 0)
        f_rows = w.efc__force                                      # [b, njmax]

        def row(k):  # force of pyramid edge k of every contact (0 where the row is past njmax)
            a = addr + k
            ok = valid & (a < self.njmax)
            return jnp.where(ok, f_rows[world, jnp.clip(a, 0, self.njmax - 1)], 0.0)

        p = [row(k) for k in range(4)]
        mu = w.contact__friction
        # MuJoCo's pyramid decoding (mj_contactForce): normal = sum of the edges, tangent i = (e_2i - e_2i+1) mu_i.
        f_contact = jnp.stack([p[0] + p[1] + p[2] + p[3] - w.contact__adhesion,
                               (p[0] - p[1]) * mu[:, 0], (p[2] - p[3]) * mu[:, 1]], axis=-1)
        f_contact = jnp.where(valid[:, None], f_contact, 0.0)
        f_world = jnp.einsum("cij,ci->cj", w.contact__frame, f_contact)  # force on geom[1] from geom[0]
        geoms = w.contact__geom
        link1, link0 = geom_link[geoms[:, 1]], geom_link[geoms[:, 0]]
        n = contacts_lib.NUM_LINKS
        seg1 = jnp.where(valid & (link1 >= 0), world * n + link1, self.batch * n)   # overflow bin at the end
        seg0 = jnp.where(valid & (link0 >= 0), world * n + link0, self.batch * n)
        per = (jax.ops.segment_sum(f_world, seg1, self.batch * n + 1)
               - jax.ops.segment_sum(f_world, seg0, self.batch * n + 1))[:-1].reshape(self.batch, n, 3)
        return jnp.einsum("bkj,bji->bki", per, palm_rot)             # R^T f per link


def backend_of(impl: str) -> Any:
    """The backend class of ``impl`` (for isinstance checks in tests)."""
    return {"jax": JaxBackend, "warp": WarpBackend}[impl]
