# A sweep on a SLURM cluster: `python -m pipeline.train -m hydra/launcher=slurm hydra.launcher.partition=NAME ...`
# (hydra-submitit-launcher's submitit_slurm with this project's defaults: one job per node slot, one task).
# Not run by the tests (no cluster here): see README "Scaling out" and docs/tuning.md.
# Every job needs the repository, the environment and the data at the same path on the nodes (a shared
# file system), and an MLflow server (mlflow.tracking_uri=http://HOST:PORT) rather than the SQLite file.
defaults:
  - submitit_slurm

timeout_min: 120          # a fold of the default profile takes minutes; profile=paper much longer
cpus_per_task: 4          # train.threads of each job; set both together
mem_gb: 8
tasks_per_node: 1
nodes: 1
partition: null           # your cluster's partition
account: null
array_parallelism: 64     # jobs of the sweep running at once
setup:                    # run on the node before the job
  - source .venv/bin/activate
