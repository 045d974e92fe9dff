#!/usr/bin/env bash
# Regenerate the committed results: the paper reproduction, every shipped study (sweeps,
# edges, worst-case searches) with its figures, then the tables of the docs from those files.
# (results/scaling.png and results/work_precision.png are benchmarks' figures: see
# benchmarks/scaling.py and benchmarks/work_precision.py.)
set -euo pipefail
cd "$(dirname "$0")/.."
# the files' `created`: the last commit of the code and the studies, so that a regenerated
# result that did not change is the same bytes (jaxsim.engine.layout.created)
export SOURCE_DATE_EPOCH="${SOURCE_DATE_EPOCH:-$(git log -1 --format=%ct -- jaxsim studies)}"
jaxsim reproduce -o results/paper --overwrite
jaxsim reproduce -o results/paper_increments --set w_source=increments --overwrite
for f in studies/*.toml; do
  s=$(basename "$f" .toml)
  case "$s" in
    edge_*) jaxsim edge "$f" --overwrite --quiet ;;
    falsify_*) jaxsim falsify "$f" --overwrite --quiet ;;
    *) jaxsim sweep "$f" --overwrite --quiet ;;
  esac
done
plot() { jaxsim plot "$@" --overwrite; }
plot results/default.h5
plot results/tau_L.h5
plot results/tau_L.h5 --metric t_conv_median
plot results/L_channels.h5
plot results/G_tau_hat0.h5 --metric t_tau_median
plot results/G_tau_hat0.h5
plot results/noise_tau.h5
plot results/w_source.h5 --metric t_tau_median
plot results/w_source.h5
plot results/frame_rate.h5 --metric t_tau_median
plot results/frame_rate.h5
plot results/tau_jitter.h5 --metric t_tau_median
plot results/tau_jitter.h5
plot results/actuators.h5 --metric t_conv_median
plot results/small_tau.h5
plot results/small_tau.h5 --metric t_tau_median
for f in results/edge_*.h5; do plot "$f"; done
plot results/edge_tau_L.h5 --over results/tau_L.h5 -o results/edge_tau_L_over_tau_L.png
plot results/edge_noise.h5 --over results/noise_tau.h5 --select w_source=oracle -o results/edge_noise_over_noise_tau.png
python -m jaxsim.analysis.tables
