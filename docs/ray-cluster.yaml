# A Ray cluster of your own machines for `dmarl train --workers N --ray-address HEAD:6379` (docs/training.md,
# "Training on a Ray cluster"). `ray up docs/ray-cluster.yaml` starts it over SSH, `ray down` stops it. Put your
# machines' addresses, SSH user and key below; every machine needs this repository at the same commit in
# ~/dmarl (the workers import the trainer's code from it) and the same CPU type as the others for bit-identical
# weights. Checked against Ray's own cluster-file schema by tests/test_workers.py; not started here (it needs
# SSH to real machines).
cluster_name: dmarl

provider:
  type: local
  head_ip: 10.0.0.1
  worker_ips: [10.0.0.2, 10.0.0.3]

auth:
  ssh_user: robot
  ssh_private_key: ~/.ssh/id_ed25519

max_workers: 2
upscaling_speed: 1.0
idle_timeout_minutes: 5

file_mounts: {}

# the project's own set-up (the pinned requirements, ray==2.60.0 among them) on every machine
setup_commands:
  - cd ~/dmarl && bash scripts/setup.sh

head_setup_commands: []
worker_setup_commands: []

# usage stats would send a report outside your network: off, as on every machine of the project
head_start_ray_commands:
  - ~/dmarl/.venv/bin/ray stop
  - RAY_USAGE_STATS_ENABLED=0 ~/dmarl/.venv/bin/ray start --head --port=6379 --include-dashboard=false --disable-usage-stats --num-cpus=$(nproc)

worker_start_ray_commands:
  - ~/dmarl/.venv/bin/ray stop
  - RAY_USAGE_STATS_ENABLED=0 ~/dmarl/.venv/bin/ray start --address=$RAY_HEAD_IP:6379 --disable-usage-stats --num-cpus=$(nproc)
