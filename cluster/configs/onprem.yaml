# Ray cluster launcher for existing machines: `ray up cluster/configs/onprem.yaml`.
# Fill in head_ip, worker_ips and auth. Each machine needs the repository at ~/hpt-farm.
cluster_name: hpt-farm
provider:
  type: local
  head_ip: HEAD_IP
  worker_ips: [WORKER_IP_1, WORKER_IP_2]
auth:
  ssh_user: USER
  ssh_private_key: ~/.ssh/id_ed25519
min_workers: 2
max_workers: 2
upscaling_speed: 1.0
idle_timeout_minutes: 30
setup_commands:
  - cd ~/hpt-farm && make setup
head_start_ray_commands:
  - cd ~/hpt-farm && .venv/bin/ray stop
  - cd ~/hpt-farm && .venv/bin/ray start --head --port=6379 --autoscaling-config=~/ray_bootstrap_config.yaml
worker_start_ray_commands:
  - cd ~/hpt-farm && .venv/bin/ray stop
  - cd ~/hpt-farm && .venv/bin/ray start --address=$RAY_HEAD_IP:6379
