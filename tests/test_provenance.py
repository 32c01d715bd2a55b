"""train/provenance.py: the versions and machine stored beside a run's figures."""

import jax

from train import provenance


def test_provenance_names_the_stack_and_the_machine():
    p = provenance.provenance()
    assert p["versions"]["jax"] == jax.__version__ and set(p["versions"]) == set(provenance.PACKAGES)
    assert p["versions"]["mujoco-mjx"] and p["versions"]["brax"]
    assert p["cpu"] and p["cpu_cores"] >= 1 and p["device"].startswith("cpu:")
    assert provenance.versions(("no-such-distribution-xyz",)) == {"no-such-distribution-xyz": None}
