#!/usr/bin/env bash
# Regenerate everything under results/: the paper reproduction, every shipped study and its
# figures. About 3 minutes on 2 cores.
set -euo pipefail
cd "$(dirname "$0")/.."
jaxsim reproduce -o results/paper
for s in default tau_L L_channels G_tau_hat0 noise_tau w_source frame_rate tau_jitter actuators; do
  jaxsim sweep "studies/$s.toml" --overwrite --quiet
done
jaxsim plot results/default.h5
jaxsim plot results/tau_L.h5
jaxsim plot results/tau_L.h5 --metric t_conv_median
jaxsim plot results/L_channels.h5
jaxsim plot results/G_tau_hat0.h5 --metric t_tau_median
jaxsim plot results/G_tau_hat0.h5
jaxsim plot results/noise_tau.h5
jaxsim plot results/w_source.h5 --metric t_tau_median
jaxsim plot results/w_source.h5
jaxsim plot results/frame_rate.h5 --metric t_tau_median
jaxsim plot results/frame_rate.h5
jaxsim plot results/tau_jitter.h5 --metric t_tau_median
jaxsim plot results/tau_jitter.h5
jaxsim plot results/actuators.h5 --metric t_conv_median
# the integrators' work–precision diagram (docs/accuracy.md; about 10 minutes on 2 cores)
python benchmarks/work_precision.py -o results/work_precision.png
