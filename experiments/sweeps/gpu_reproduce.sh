#!/usr/bin/env bash
# The paper's main comparison on one GPU, sized for about 10 minutes on an H100:
# collect (or reuse) a simulator dataset, train `paper` and `no_attention` on it,
# drive the corl2017 suite with both, write the report.
#
#   bash experiments/sweeps/gpu_reproduce.sh            # defaults below
#   EPISODES=400 STEPS=6000 bash experiments/sweeps/gpu_reproduce.sh
#
# Needs a CUDA build of jaxlib in .venv (pip install -c requirements.lock "jax[cuda12]"
# with the same jax version); on a CPU this runs too, very slowly.
set -euo pipefail
cd "$(dirname "$0")/../.."
make install

EPISODES=${EPISODES:-300}        # x 2 files x 200 frames = 120k frames
STEPS=${STEPS:-4000}             # batch 64: about 2 epochs of that data
SUITE_EPISODES=${SUITE_EPISODES:-25}  # the full corl2017 suite: 25 pairs per task/town/weather
ROOT=${ROOT:-workdirs/gpu_reproduce}
DATA=${DATA:-data/sim_town1_gpu}

PY=.venv/bin/python
$PY -c "import jax; print('devices:', jax.devices())"
start=$(date +%s)
$PY -m jaxdrive.sim.collect --out="$DATA" --episodes="$EPISODES" --batch=64
echo "collected in $(( $(date +%s) - start )) s"
$PY -m jaxdrive.sweep --sweep=paper_tables --root="$ROOT" --suite=corl2017 \
  --episodes="$SUITE_EPISODES" \
  --set=data.source=sim --set=data.corl2017_dir="$DATA" --set=data.sim.episodes="$EPISODES" \
  --set=num_train_steps="$STEPS" --set=log_every_steps=100 --set=eval_every_steps=1000 \
  --set=checkpoint_every_steps=1000 --set=data.num_workers=8
echo "total $(( $(date +%s) - start )) s"
cat "$ROOT/paper_tables/report/report.md"
