# Ray cluster launcher on AWS: from the root of a clone, `ray up cluster/configs/aws.yaml`.
# The launching machine needs AWS credentials, the repository's .venv and boto3 in it
# (`.venv/bin/pip install boto3==1.44.5`); docs/cluster.md, "AWS", walks through it.
# Fill in DEBIAN_12_AMI (the region's Debian 12 image: scripts/install-system.sh is written for
# Debian 12, the system this project is tested on).
cluster_name: hpt-farm
max_workers: 10
upscaling_speed: 1.0
idle_timeout_minutes: 10

# `ray up` copies this machine's Ray token (~/.ray/auth_token, created if missing) to every node and
# starts Ray with RAY_AUTH_MODE=token: every node, and every machine that runs `farm` against the
# cluster, must present it.
auth_mode: token

provider:
  type: aws
  region: us-west-2
  availability_zone: us-west-2a,us-west-2b
  cache_stopped_nodes: false

auth:
  ssh_user: admin   # the Debian images' user

available_node_types:
  # The driver (`farm generate`, `farm eval` started with `ray exec` or `ray attach`) and the GCS.
  # CPU 0: simulator actors go to the workers, so the driver keeps its cores for writing shards.
  head:
    resources: {CPU: 0}
    node_config:
      InstanceType: m6i.xlarge
      ImageId: DEBIAN_12_AMI
      BlockDeviceMappings:
        - DeviceName: /dev/xvda
          Ebs: {VolumeSize: 200, VolumeType: gp3}
  # Simulation: one simulator actor per CPU (cluster.ACTOR_DEFAULTS asks num_cpus=1), rendered on
  # the CPU with Mesa. Spot instances: a lost node loses no episode (docs/cluster.md, Fault tolerance).
  cpu_sim:
    min_workers: 0
    max_workers: 8
    resources: {CPU: 16}
    node_config:
      InstanceType: c6i.4xlarge
      ImageId: DEBIAN_12_AMI
      InstanceMarketOptions: {MarketType: spot}
      BlockDeviceMappings:
        - DeviceName: /dev/xvda
          Ebs: {VolumeSize: 100, VolumeType: gp3}
  # Training (`farm train`) and GPU policy servers for evaluation: one A10G each.
  gpu_train:
    min_workers: 0
    max_workers: 2
    resources: {CPU: 4, GPU: 1}
    node_config:
      InstanceType: g5.xlarge
      ImageId: DEBIAN_12_AMI
      BlockDeviceMappings:
        - DeviceName: /dev/xvda
          Ebs: {VolumeSize: 200, VolumeType: gp3}
    # Debian's NVIDIA driver (non-free) before the common setup; torch from requirements.lock is the
    # CUDA build on PyPI.
    initialization_commands:
      - "sudo sed -i 's/^Components: main$/Components: main contrib non-free non-free-firmware/' /etc/apt/sources.list.d/debian.sources"
      - sudo apt-get update -qq
      - sudo DEBIAN_FRONTEND=noninteractive apt-get install -y -qq linux-headers-cloud-amd64 nvidia-driver firmware-misc-nonfree
      - sudo modprobe nvidia
head_node_type: head

# The launching machine's clone, without what .gitignore lists (.venv, .deps, out, ...): every node
# runs the same commit, and the manifests record it.
file_mounts:
  ~/hpt-farm: .
rsync_filter:
  - .gitignore

setup_commands:
  - sudo apt-get update -qq && sudo DEBIAN_FRONTEND=noninteractive apt-get install -y -qq git make python3-venv
  - cd ~/hpt-farm && make setup
# The autoscaler on the head starts EC2 instances through boto3, which requirements.lock leaves out.
head_setup_commands:
  - cd ~/hpt-farm && .venv/bin/pip install -q boto3==1.44.5 && .venv/bin/pip check
worker_setup_commands: []

# No dashboard (the farm does not need it; with ray[default] installed it would bind 127.0.0.1
# only). Ray's other ports are open only inside the cluster's security group, which `ray up` creates.
head_start_ray_commands:
  - cd ~/hpt-farm && .venv/bin/ray stop
  - >-
    cd ~/hpt-farm && ulimit -n 65536 && .venv/bin/ray start --head --port=6379
    --autoscaling-config=~/ray_bootstrap_config.yaml --include-dashboard=false
    --system-config='{"max_direct_call_object_size": 8388608, "worker_niceness": 0}'
worker_start_ray_commands:
  - cd ~/hpt-farm && .venv/bin/ray stop
  - cd ~/hpt-farm && ulimit -n 65536 && .venv/bin/ray start --address=$RAY_HEAD_IP:6379
