#!/usr/bin/env bash
# The bench tier of the tests (marked `bench`): the bench's baselines against the engine, the
# benchmark scripts, Dask, killed and interrupted processes, whole studies. CI runs the rest
# (README, "Set up"); run this with the benchmarks, before a release, on both cores.
set -euo pipefail
cd "$(dirname "$0")/.."
python -m pytest -q -n 2 -m bench "$@"
