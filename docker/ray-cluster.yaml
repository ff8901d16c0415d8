# A gcpi Ray cluster on AWS for `ray up`: one CPU head (the sweep driver, the autoscaler, the MLflow
# server) and GPU workers the autoscaler adds and removes with the sweep's demand. Every node runs the
# gcpi GPU image (docker/Dockerfile); nothing is pip-installed on the nodes.
#
# Fill in the placeholders into a copy (README, "Running on a cluster"):
#   ACCOUNT_ID   your AWS account (the ECR registry and the two instance profiles)
#   YOUR-BUCKET  an S3 bucket: Ray Tune storage, published datasets and MLflow's artifacts
#   ami-REPLACE-ME  the region's "Deep Learning Base OSS Nvidia Driver GPU AMI (Ubuntu 22.04)"
#                   (NVIDIA driver, Docker and the NVIDIA container toolkit):
#     aws ec2 describe-images --region us-west-2 --owners amazon --query 'sort_by(Images,&CreationDate)[-1].ImageId' \
#       --filters 'Name=name,Values=Deep Learning Base OSS Nvidia Driver GPU AMI (Ubuntu 22.04)*'
#
# Storage: GCPI_STORAGE=s3://YOUR-BUCKET/gcpi on every node (Ray Tune's experiment state and
# checkpoints, and the datasets runs publish, which trials on other nodes download and hash-check).
#
# Tracking store: an `mlflow server` on the head, port 5000, artifacts proxied to
# s3://YOUR-BUCKET/gcpi/mlflow-artifacts. Its backend is
#   * Postgres when ~/.gcpi/mlflow-backend-store-uri exists on the head (uncomment its file mount;
#     one line `postgresql://mlflow:PASSWORD@HOST:5432/mlflow`, e.g. an RDS instance in the VPC; the
#     file is copied with its mode, so chmod 600 it; the password never enters this file);
#   * else SQLite on the head's disk, ~/gcpi-runs/mlflow.db, for small clusters. Its limit: SQLite takes
#     one writer at a time (the server then runs 1 worker process; gcpi retries "database is locked"
#     for GCPI_TRACKING_RETRY_S), so it suits a few GPU nodes whose trials report every few thousand
#     steps, not tens of nodes (not measured here: a judgement, use Postgres when in doubt); and the
#     file lives and dies with the head: copy it off before `ray down`
#     (`ray rsync-down cluster.yaml /home/ray/gcpi-runs/mlflow.db .`), or use Postgres.
#
# Security (Ray >= 2.52 for token authentication):
#   * Ray token authentication: every node gets this machine's ~/.ray/auth_token (the file mount
#     below; create it with `ray get-auth-token --generate`) and starts Ray with RAY_AUTH_MODE=token,
#     so a process that reaches a Ray port without the token is refused. Never set it to `disabled`.
#   * The dashboard (and the job API behind it) listens on the head's 127.0.0.1 only; reach it with
#     `ray dashboard cluster.yaml` (an ssh tunnel to http://127.0.0.1:8265 on your machine).
#   * Network: the launcher's security group admits ssh (22) from anywhere and everything else only
#     from the cluster's own nodes. MLflow binds 0.0.0.0 on the head because the trials on the
#     workers log to it; outside the cluster it is reached through the ssh tunnel
#     `ray dashboard -p 5000 --remote-port 5000 cluster.yaml`, never a public port. Its
#     --allowed-hosts admits only the Host names the trials and the tunnel use (the head's private
#     address, localhost, 127.0.0.1): a page that points another name at the head (DNS rebinding)
#     is refused.
#   * Secrets: the sweep driver passes its trials only gcpi's own variables that hold no secret
#     (gcpi/platform/execution/sweep.py, _init_ray), and gcpi refuses a tracking or storage URI with a password
#     in it. A secret a trial needs is the worker node's own: the instance profile for the bucket, or
#     a 0600 file in file_mounts that its client reads (~/.mlflow/credentials for an MLflow server
#     with auth, ~/.pgpass for Postgres, ~/.aws/credentials); never a value in this file.
# Ports on the head: 22 ssh (the only one open beyond the cluster); 6379 GCS (Ray's control plane,
# every node and driver connects here); 8265 dashboard + job submission API (127.0.0.1 only);
# 10001 Ray Client server (token-checked; gcpi does not use it); 8076 object manager (object
# transfers between nodes); 52365 dashboard agent; 10002-19999 Ray worker processes; 5000 MLflow.
# Workers: 8076, 52365 and 10002-19999 likewise, all inside the security group.

cluster_name: gcpi

max_workers: 8
upscaling_speed: 1.0
idle_timeout_minutes: 10

provider:
  type: aws
  region: us-west-2
  # `ray down` terminates the instances (nothing stopped and left billing disk).
  cache_stopped_nodes: false

auth:
  ssh_user: ubuntu

docker:
  image: ACCOUNT_ID.dkr.ecr.us-west-2.amazonaws.com/gcpi:0.1.0-cuda
  container_name: gcpi
  pull_before_run: true
  # Ray adds --runtime=nvidia on nodes with GPUs and sizes --shm-size itself.
  run_options:
    - --ulimit nofile=65536:65536
    - -e GCPI_STORAGE=s3://YOUR-BUCKET/gcpi
    - -e XLA_PYTHON_CLIENT_PREALLOCATE=false
    - -e MUJOCO_GL=egl

file_mounts:
  # Ray's token, the same on every node (and on the machine that submits the sweep).
  "~/.ray/auth_token": "~/.ray/auth_token"
  # Postgres tracking backend: one line, the SQLAlchemy URI (see above).
  # "~/.gcpi/mlflow-backend-store-uri": "~/.gcpi/mlflow-backend-store-uri"
  # A secret the trials need, as a 0600 file every node gets (see Security above), e.g.:
  # "~/.mlflow/credentials": "~/.mlflow/credentials"

available_node_types:
  gcpi.head:
    # No trial runs on the head: it keeps the driver, the autoscaler and MLflow responsive.
    resources: {CPU: 0}
    min_workers: 0
    max_workers: 0
    node_config:
      InstanceType: m6i.2xlarge
      ImageId: ami-REPLACE-ME
      # EC2 (to launch workers, iam:PassRole on gcpi-worker), ECR read, the bucket.
      IamInstanceProfile:
        Arn: arn:aws:iam::ACCOUNT_ID:instance-profile/gcpi-head
      BlockDeviceMappings:
        - DeviceName: /dev/sda1
          Ebs: {VolumeSize: 200, VolumeType: gp3}
  gcpi.gpu:
    # One A10G (24 GB) and 8 vCPUs: four trials of {cpu: 2, gpu: 0.25} (sweeps/thesis/explore_methods.yaml)
    # or two of {cpu: 2, gpu: 0.5} per node.
    resources: {CPU: 8, GPU: 1}
    min_workers: 0
    max_workers: 8
    node_config:
      InstanceType: g5.2xlarge
      ImageId: ami-REPLACE-ME
      # ECR read and the bucket only.
      IamInstanceProfile:
        Arn: arn:aws:iam::ACCOUNT_ID:instance-profile/gcpi-worker
      BlockDeviceMappings:
        - DeviceName: /dev/sda1
          Ebs: {VolumeSize: 200, VolumeType: gp3}
      # Spot workers are fine for gcpi: a trial whose node goes away is retried from its checkpoint.
      # InstanceMarketOptions: {MarketType: spot}

head_node_type: gcpi.head

# On the host, before the container starts: log Docker in to the registry (the instance profile's
# ECR read permission).
initialization_commands:
  - >-
    aws ecr get-login-password --region us-west-2 |
    docker login --username AWS --password-stdin ACCOUNT_ID.dkr.ecr.us-west-2.amazonaws.com

# The image is the installation: nothing to set up on the nodes.
setup_commands: []
head_setup_commands: []
worker_setup_commands: []

head_start_ray_commands:
  - ray stop
  - >-
    ulimit -n 65536;
    export RAY_AUTH_MODE=token;
    ray start --head --port=6379 --object-manager-port=8076 --ray-client-server-port=10001
    --dashboard-host=127.0.0.1 --dashboard-port=8265 --num-cpus=0 --num-gpus=0
    --autoscaling-config=~/ray_bootstrap_config.yaml
  # The tracking store, and ~/gcpi.env for the sweep driver: the trials on the workers log to the
  # head's private address, so the driver must name that one, not 127.0.0.1.
  - >-
    mkdir -p ~/gcpi-runs;
    HEAD_IP=$(hostname -I | awk '{print $1}');
    printf 'export MLFLOW_TRACKING_URI=http://%s:5000\nexport GCPI_STORAGE=%s\n' "$HEAD_IP" "$GCPI_STORAGE" > ~/gcpi.env;
    if [ -s ~/.gcpi/mlflow-backend-store-uri ]; then
    export MLFLOW_BACKEND_STORE_URI="$(cat ~/.gcpi/mlflow-backend-store-uri)"; WORKERS=4;
    else export MLFLOW_BACKEND_STORE_URI="sqlite:///$HOME/gcpi-runs/mlflow.db"; WORKERS=1; fi;
    if [ -f ~/mlflow.pid ]; then kill "$(cat ~/mlflow.pid)" 2>/dev/null; sleep 2; fi;
    MLFLOW_SERVER_ENABLE_JOB_EXECUTION=false nohup mlflow server --host 0.0.0.0 --port 5000
    --allowed-hosts "$HEAD_IP:5000,$HEAD_IP,localhost:5000,localhost,127.0.0.1:5000,127.0.0.1"
    --workers "$WORKERS" --artifacts-destination "$GCPI_STORAGE/mlflow-artifacts"
    > ~/mlflow.log 2>&1 &
    echo $! > ~/mlflow.pid

worker_start_ray_commands:
  - ray stop
  - >-
    ulimit -n 65536;
    export RAY_AUTH_MODE=token;
    ray start --address=$RAY_HEAD_IP:6379 --object-manager-port=8076
