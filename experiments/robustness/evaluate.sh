#!/bin/bash
# The same two grids over both batches (20 episodes a cell), then the comparison.
# Run from the repository root: bash experiments/robustness/evaluate.sh
set -e
for batch in nominal randomized; do
  runs=(experiments/robustness/runs/$batch/seed*)
  ddpg-jax robustness "${runs[@]}" --episodes 20 --out experiments/robustness/$batch/sweeps
  ddpg-jax robustness "${runs[@]}" --episodes 20 --out experiments/robustness/$batch/mass_length \
    --grid mass=0.5,0.7,1,1.3,1.5 --grid length=0.6,0.8,1,1.2,1.4
done
python experiments/robustness/compare.py
