# One-off analysis (2026-12-14), not a benchmark: python -m benchmarks.probes.broadphase_probe OBJECT [SCENES]
# PRIVATE MJX API: this probe measures MJX's own broad phase, so it needs two things MJX does not make public:
# its collision groups (mujoco.mjx._src.collision_driver._geom_groups) and the per-slot contact distances and geoms
# of MJX's JAX implementation (mjx.Data._impl.contact). No public route gives either (mjx.Data's public fields
# hold no contacts; C MuJoCo's contacts are not MJX's slots). It may break with any MJX upgrade; it was last run
# with mujoco-mjx 3.17.0. Its result is in benchmarks/RESULTS.md (2026-12-14, "MJX's max_geom_pairs broad phase").
"""(The bound used by the env is `mjx_grasp/broadphase.py`, exact segment-segment in JAX; this one-off samples it.)
How many candidate pairs per MJX collision group are ever within bounding-sphere reach (the quantity MJX's
max_geom_pairs broad phase ranks by), and how many are in contact, over CT-style and random-action episodes."""
import sys, time, numpy as np, jax, jax.numpy as jnp
from mujoco.mjx._src import collision_driver as cd
from mjx_grasp import env as env_lib, baselines
from mjx_grasp.scene import SceneConfig

obj = sys.argv[1]; n = int(sys.argv[2]) if len(sys.argv) > 2 else 64
# As when the record was made (2026-12-14): every pair collided (the default has culled the donut and the tape
# since, which would leave MJX's slots a per-scene subset) and the 2 ms physics step of that date.
env = env_lib.make_env((obj,), contacts=False, preset="short", num_envs=n, 
                        scene=SceneConfig(max_pairs=0, timestep=0.002))
sc = env.scenes[0]; mjm = sc.mj_model
groups = cd._geom_groups(mjm)
grid = np.array(baselines.ct_grid(), np.float32)
half = n // 2
ct_act = jnp.asarray(grid[np.arange(half) % len(grid)])

def run(rng):
    s = env.reset(rng)
    def body(s, k):
        rnd = jax.random.uniform(k, (n - half, 4), minval=-1, maxval=1)
        s = env.step(s, jnp.concatenate([ct_act, rnd]))
        d = s.pipeline_state[0]
        return s, (d.geom_xpos, d.geom_xmat[..., 2], d._impl.contact.dist, d._impl.contact.geom)
    _, out = jax.lax.scan(body, s, jax.random.split(rng, env.episode_length))
    return out
t0 = time.time()
xpos, zax, dist, cgeom = jax.device_get(jax.jit(run)(jax.random.PRNGKey(1)))   # xpos [T, n, G, 3], dist [T, n, C]
print(obj, "episode", env.episode_length, "steps", n, "scenes", f"{time.time()-t0:.0f} s", "slots", dist.shape[-1])
rb = mjm.geom_rbound
CAPSULE = 3


def seg_point(a, b, p):
    """Distance from points p to segments [a, b] (broadcast over leading axes)."""
    ab, ap = b - a, p - a
    t = np.clip((ap * ab).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-12), 0, 1)
    return np.linalg.norm(ap - t[..., None] * ab, axis=-1)


def seg_seg(a0, a1, b0, b1, n=33):
    """Segment-segment distance, by sampling one segment finely plus the exact point-segment distance (a lower
    bound needs the exact minimum: sampling overestimates by at most half a sample step, subtracted)."""
    t = np.linspace(0, 1, n)[:, None]
    pts = a0[..., None, :] + t * (a1 - a0)[..., None, :]                      # [..., n, 3]
    d = seg_point(b0[..., None, :], b1[..., None, :], pts).min(-1)
    return d - 0.5 * np.linalg.norm(a1 - a0, axis=-1) / (n - 1)


def tight_lower_bound(g):
    """A lower bound on the distance of each pair [T, n, P]: capsules as their segments (radius subtracted), other
    geoms as their bounding spheres. Tighter than MJX's sphere-sphere bound for long capsules."""
    i, j = g[:, 0], g[:, 1]
    def seg(k):
        half = mjm.geom_size[k, 1]
        return xpos[:, :, k] - half[:, None] * zax[:, :, k], xpos[:, :, k] + half[:, None] * zax[:, :, k]
    ci, cj = mjm.geom_type[i] == CAPSULE, mjm.geom_type[j] == CAPSULE
    ri = np.where(ci, mjm.geom_size[i, 0], rb[i]); rj = np.where(cj, mjm.geom_size[j, 0], rb[j])
    if ci.all() and cj.all():
        d = seg_seg(*seg(i), *seg(j))
    elif ci.all():
        d = seg_point(*seg(i), xpos[:, :, j])
    elif cj.all():
        d = seg_point(*seg(j), xpos[:, :, i])
    else:
        d = np.linalg.norm(xpos[:, :, j] - xpos[:, :, i], axis=-1)
    return d - (ri + rj)
for key, pairs in groups.items():
    g = np.array([(a, b) for a, b, _ in pairs])
    sd = np.linalg.norm(xpos[:, :, g[:, 1]] - xpos[:, :, g[:, 0]], axis=-1) - (rb[g[:, 0]] + rb[g[:, 1]])  # [T,n,P]
    within = (sd <= 0).sum(-1)
    # Per pair of this group, at each step: touching (any of its contact slots with dist < 0), and its rank by
    # sphere distance (what MJX's top-k keeps): would a cull to k pairs keep every touching pair?
    pair_index = {tuple(x): i for i, x in enumerate(g)}
    slot_pair = np.array([pair_index.get(tuple(x), -1) for x in cgeom[0, 0]])   # [C], -1: another group's
    touching = np.zeros(sd.shape, bool)                                          # [T, n, P]
    for i in np.unique(slot_pair[slot_pair >= 0]):
        touching[..., i] = (dist[..., slot_pair == i] < 0).any(-1)
    rank = np.argsort(np.argsort(sd, axis=-1), axis=-1)                         # [T, n, P]
    incontact_pairs = touching.sum(-1)
    worst_rank = int(rank[touching].max()) if touching.any() else -1
    lb = tight_lower_bound(g)
    assert not (touching & (lb > 1e-6)).any(), "the lower bound excludes a touching pair: it is not a bound"
    maybe = (lb <= 0).sum(-1)
    lrank = np.argsort(np.argsort(lb, axis=-1), axis=-1)
    worst_lrank = int(lrank[touching].max()) if touching.any() else -1
    print(f"  {[int(t) for t in key.types]} data {key.data_ids} pairs {len(g)}: "
          f"sphere-overlap max {within.max()} p99 {np.percentile(within, 99):.0f} mean {within.mean():.1f}; "
          f"in contact max {incontact_pairs.max()}; worst sphere-rank of a touching pair {worst_rank}; "
          f"segment bound: may touch max {maybe.max()} p99 {np.percentile(maybe, 99):.0f}, worst rank {worst_lrank}")
