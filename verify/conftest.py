"""Test-session settings: strict numerics and a fixed XLA thread count (set before jax loads)."""

import os

# Reproducible numerics whatever the core count: XLA's YNNPACK dot fusions split work by thread
# count (a 2-core and a 1-core run then differ), so they are turned off for the tests; subprocesses
# inherit it. (The older --xla_cpu_multi_thread_eigen / intra_op_parallelism_threads flags have no
# effect on jax 0.10.2's CPU backend.)
os.environ.setdefault("XLA_FLAGS", "--xla_cpu_experimental_ynn_fusion_type=")
# The portability pass of `make verify` (VERIFY_ISA=SSE4_2): XLA emits code for an older instruction
# set, as on another CPU model, so a pin or learning margin that holds on one CPU only fails here.
if os.environ.get("VERIFY_ISA") and "--xla_cpu_max_isa" not in os.environ["XLA_FLAGS"]:
    os.environ["XLA_FLAGS"] += f" --xla_cpu_max_isa={os.environ['VERIFY_ISA']}"
os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
os.environ.setdefault("RAY_AUTH_MODE", "disabled")
os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")  # a local Ray instance on 127.0.0.1 (common.sweep.init_ray)

import jax  # noqa: E402

jax.config.update("jax_numpy_rank_promotion", "raise")  # DESIGN.md "Adopt" 6
