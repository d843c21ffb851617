# A 2-point grid on the smoke DAG (after `make smoke`): tests/dag/test_dag_sweep.py runs it.
target: train_meta@goal
jobs: 2
grid:
  train_meta.steps: [10, 20]
