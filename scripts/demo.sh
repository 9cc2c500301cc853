#!/usr/bin/env bash
# Sets everything up, then trains GAC on walker-walk for 20k env steps while an evaluator process
# scores each policy checkpoint and renders videos; ends by plotting the learning curves.
# Rerunning resumes the run or, once it is finished, only re-plots.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
export MUJOCO_GL=${MUJOCO_GL:-osmesa}
workdir=runs/demo/walker-walk-gac
.venv/bin/python -m gac_dmc.evaluate --workdir="$workdir" --wait_for_run --num_episodes=5 \
  --poll_seconds=5 &
evaluator=$!
trap 'kill $evaluator 2>/dev/null || true' EXIT
.venv/bin/python -m gac_dmc.train --config=configs/walker.py --workdir="$workdir" \
  --config.num_env_steps=20000 --config.warmup_steps=5000 \
  --config.eval_interval=5000 --config.checkpoint_interval=5000 --config.num_threads=1
wait $evaluator
trap - EXIT
.venv/bin/python -m gac_dmc.plot "$workdir"
echo
echo "Scores: $workdir/eval/scores.jsonl"
echo "Video of the final policy: $workdir/eval/videos/20000.mp4"
echo "Learning curves: $workdir/plots/learning_curves.png"
echo "TensorBoard: .venv/bin/tensorboard --logdir $workdir"
