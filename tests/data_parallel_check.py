"""Data-parallel training check, run in a subprocess by tests/test_data_parallel.py.

    XLA_FLAGS=--xla_force_host_platform_device_count=4 python tests/data_parallel_check.py OUT.json
    python tests/data_parallel_check.py OUT.json --process-id I --num-processes 2 --port P

Generates one fixed global batch (B states x K actions) of the two-link cabinet and runs a few train
steps on it (a) with the batch on one device and (b) sharded over every visible device (all
processes' devices with --num-processes), parameters replicated; writes both loss sequences.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
os.environ.setdefault("JAX_PLATFORMS", "cpu")


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("out")
    ap.add_argument("--process-id", type=int, default=None)
    ap.add_argument("--num-processes", type=int, default=1)
    ap.add_argument("--port", type=int, default=12355)
    ap.add_argument("--model-xml", default=None)
    args = ap.parse_args()
    import jax

    if args.num_processes > 1:
        jax.config.update("jax_cpu_collectives_implementation", "gloo")
        jax.distributed.initialize(f"127.0.0.1:{args.port}", args.num_processes, args.process_id)
    import numpy as np
    from jax.sharding import NamedSharding
    from jax.sharding import PartitionSpec as P

    from mjx_iad import training
    from mjx_iad.model import MotionPrior, MotionPriorConfig
    from mjx_iad.observe.camera import CameraConfig
    from mjx_iad.observe.pointcloud import PointCloudConfig
    from mjx_iad.sim.interaction import Engine, EngineConfig
    from mjx_iad.sim.library import LibraryConfig, build_library, to_device

    n, b, k = 128, 4, 2
    cfg = dataclasses.replace(
        training.preset("cpu"),
        points=n,
        states=b,
        actions_per_state=k,
        warmup_steps=1,
        model=MotionPriorConfig.tiny(),  # the check is the sharding, not the network: compile the smallest
    )
    lib, _ = build_library([Path(args.model_xml).parent], LibraryConfig(num_points=1024))
    engine = Engine(
        EngineConfig(camera=CameraConfig(height=32, width=32), cloud=PointCloudConfig(num_points=n))
    )
    # The same global batch on every process: generated on the host CPU device, then laid out.
    local = jax.local_devices()[0]
    batch = jax.device_get(
        engine.generate(
            jax.device_put(jax.random.PRNGKey(0), local), jax.device_put(to_device(lib), local), b, k
        )
    )
    model = MotionPrior(cfg.model)
    tx = training.make_optimizer(cfg)
    step = training.make_train_step(model, tx, cfg)
    losses = {}
    devices_total = jax.device_count()
    for name, devices in (("single", jax.local_devices()[:1]), ("sharded", jax.devices())):
        mesh = jax.sharding.Mesh(np.array(devices), ("data",))
        replicated, sharded = NamedSharding(mesh, P()), NamedSharding(mesh, P("data"))
        put = training.put_global
        state = put(training.init_state(model, tx, cfg), replicated)
        data = put(batch, sharded)
        fn = jax.jit(step, donate_argnums=(0,))
        seq = []
        for _ in range(3):
            state, m = fn(state, data)
            seq.append(float(m["loss"]))
        losses[name] = seq
    if args.num_processes > 1:
        jax.distributed.shutdown()  # both processes leave together, right after the last collective
    if args.process_id in (None, 0):
        Path(args.out).write_text(
            json.dumps({"devices": devices_total, "processes": args.num_processes, **losses})
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
