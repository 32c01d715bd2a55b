# One-off analysis (2026-12-14), not a benchmark: python results/ablation/broadphase_probe.py OBJECT [SCENES]
"""How many candidate pairs per MJX collision group are ever within bounding-sphere reach (the quantity MJX's
max_geom_pairs broad phase ranks by), and how many are in contact, over CT-style and random-action episodes."""
import sys, time, numpy as np, jax, jax.numpy as jnp
from mujoco.mjx._src import collision_driver as cd
from mjx_grasp import env as env_lib, baselines

obj = sys.argv[1]; n = int(sys.argv[2]) if len(sys.argv) > 2 else 64
env = env_lib.make_env((obj,), contacts=False, preset="short", num_envs=n)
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
        return s, (d.geom_xpos, d._impl.contact.dist, d._impl.contact.geom)
    _, out = jax.lax.scan(body, s, jax.random.split(rng, env.episode_length))
    return out
t0 = time.time()
xpos, dist, cgeom = jax.device_get(jax.jit(run)(jax.random.PRNGKey(1)))   # xpos [T, n, G, 3], dist [T, n, C]
print(obj, "episode", env.episode_length, "steps", n, "scenes", f"{time.time()-t0:.0f} s", "slots", dist.shape[-1])
rb = mjm.geom_rbound
for key, pairs in groups.items():
    g = np.array([(a, b) for a, b, _ in pairs])
    sd = np.linalg.norm(xpos[:, :, g[:, 1]] - xpos[:, :, g[:, 0]], axis=-1) - (rb[g[:, 0]] + rb[g[:, 1]])  # [T,n,P]
    within = (sd <= 0).sum(-1)
    # contacts of this group's pairs with dist < 0 (in contact), counted per pair
    gs = {tuple(x) for x in g}
    cg = cgeom[0, 0]
    mask = np.array([tuple(x) in gs for x in cg])
    incontact_pairs = np.zeros(within.shape, int)
    if mask.any():
        slot_pairs = cg[mask]
        d_ = dist[:, :, mask] < 0
        uniq, inv = np.unique(slot_pairs, axis=0, return_inverse=True)
        per_pair = np.zeros(d_.shape[:2] + (len(uniq),), bool)
        for j in range(len(uniq)):
            per_pair[..., j] = d_[..., inv.ravel() == j].any(-1)
        incontact_pairs = per_pair.sum(-1)
        # rank of each touching pair by sphere distance: would top-k keep it?
    order = np.argsort(np.argsort(sd, axis=-1), axis=-1)   # rank of each pair [T,n,P]
    worst_rank = -1
    if mask.any():
        pair_index = {tuple(x): i for i, x in enumerate(g)}
        for j, up in enumerate(uniq):
            hit = per_pair[..., j]
            if hit.any():
                worst_rank = max(worst_rank, int(order[..., pair_index[tuple(up)]][hit].max()))
    print(f"  {[int(t) for t in key.types]} data {key.data_ids} pairs {len(g)}: "
          f"sphere-overlap max {within.max()} p99 {np.percentile(within, 99):.0f} mean {within.mean():.1f}; "
          f"in contact max {incontact_pairs.max()}; worst sphere-rank of a touching pair {worst_rank}")
