"""One measurement of ``jaxsim bench`` in a fresh process: ``python -m jaxsim.bench IMPL TRIALS
DURATION DTYPE NOISE BLOCK [AXIS TRAJECTORY]``; prints one JSON line."""

import json
import sys

from ..engine.devices import configure_cpu_devices

configure_cpu_devices()  # before JAX starts: one XLA CPU device per core, as the CLI does

from .throughput import worker  # noqa: E402

impl, trials, duration, dtype, noise, block = sys.argv[1:7]
axis, trajectory = (sys.argv[7:9] + ["none", "bezier"][len(sys.argv[7:9]):])
print(json.dumps(worker(impl, int(trials), float(duration), dtype, noise, int(block) or None,
                        axis, trajectory)))
