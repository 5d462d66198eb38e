# Ray cluster launcher config: a CPU cluster on AWS EC2 running the amr-ray image.
#
#   ray up deploy/cluster-aws.yaml            # start (or update) the cluster
#   ray dashboard deploy/cluster-aws.yaml     # forward the dashboard/job API to 127.0.0.1:8265
#   ray job submit --address http://127.0.0.1:8265 ...   (see deploy/README.md)
#   ray down deploy/cluster-aws.yaml          # tear it down (results stay in S3)
#
# Sized for the paper's protocol: 10 AMR + 2 baseline = 12 trials per generation, one trial
# per CPU, so 3 workers x 4 vCPUs run a whole generation at once. The head advertises 0 CPUs:
# it runs the GCS, the dashboard/job server and the Tune driver, and no trial.
# Replace the image, the bucket and the account id (123456789012) with yours.
cluster_name: amr-ray

max_workers: 3
upscaling_speed: 1.0
idle_timeout_minutes: 10

# Every setup and `ray start` command runs inside this container on every node.
docker:
  image: ghcr.io/your-org/amr-ray:0.1.0-ray2.61.0-py311-cpu
  container_name: amr_ray
  pull_before_run: true
  run_options:
    - --ulimit nofile=65536:65536

provider:
  type: aws
  region: us-west-2
  availability_zone: us-west-2a,us-west-2b
  # Terminate (not stop) nodes on scale-down / `ray down`: nothing lives on node disks.
  cache_stopped_nodes: false

auth:
  ssh_user: ubuntu

available_node_types:
  head:
    # 0 CPUs: no trial is scheduled on the head (the launcher passes this to `ray start`).
    resources: {"CPU": 0}
    node_config:
      InstanceType: m5.large
      BlockDeviceMappings:
        - DeviceName: /dev/sda1
          Ebs:
            VolumeSize: 100
      # Reads/writes s3://your-bucket/amr-ray (the driver writes the results store there).
      # Without this, Ray gives the head its default ray-autoscaler-v1 profile.
      IamInstanceProfile:
        Arn: arn:aws:iam::123456789012:instance-profile/amr-ray-node
  cpu_worker:
    min_workers: 3
    max_workers: 3
    # CPUs are detected from the instance type (c5.xlarge: 4 vCPUs -> 4 trials at a time).
    resources: {}
    node_config:
      InstanceType: c5.xlarge
      BlockDeviceMappings:
        - DeviceName: /dev/sda1
          Ebs:
            VolumeSize: 100
      # Workers write trial checkpoints to S3 as well: they need the same S3 access.
      IamInstanceProfile:
        Arn: arn:aws:iam::123456789012:instance-profile/amr-ray-node
      # Spot workers are fine: a preempted trial is retried on another node from its last
      # checkpoint in S3 (ray.max_failures). Uncomment to use them.
      # InstanceMarketOptions:
      #   MarketType: spot

head_node_type: head

# The code and its dependencies are in the image; nothing to copy or install per node.
file_mounts: {}
cluster_synced_files: []
file_mounts_sync_continuously: false
rsync_exclude: []
rsync_filter: []
initialization_commands: []
setup_commands: []
head_setup_commands: []
worker_setup_commands: []

# The launcher's standard start commands (these run inside the container on the EC2 nodes).
head_start_ray_commands:
  - ray stop
  - ulimit -n 65536; ray start --head --port=6379 --object-manager-port=8076 --autoscaling-config=~/ray_bootstrap_config.yaml --dashboard-host=0.0.0.0 --disable-usage-stats

worker_start_ray_commands:
  - ray stop
  - ulimit -n 65536; ray start --address=$RAY_HEAD_IP:6379 --object-manager-port=8076 --disable-usage-stats
