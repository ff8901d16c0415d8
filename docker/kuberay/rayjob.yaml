# One gcpi sweep as a KubeRay RayJob: KubeRay starts a Ray cluster of its own (a CPU head, GPU workers
# the autoscaler adds up to 8), submits `gcpi sweep` to it as the job's driver, and deletes the cluster
# when the sweep ends. The sweep logs to the namespace's tracking store (docker/kuberay/raycluster.yaml,
# the objects labelled app.kubernetes.io/component=tracking) and keeps its state in the bucket, so
# `gcpi resume thesis-explore-methods` from another RayJob (or the long-lived RayCluster) continues it.
#
#   kubectl -n gcpi apply -f docker/kuberay/rayjob.yaml
#   kubectl -n gcpi logs -f job/gcpi-explore-methods        # the driver's output (the submitter's)
#
# Replace REGISTRY as in raycluster.yaml. Secrets as there: gcpi-ray-token (key auth_token),
# gcpi-s3 (optional).
#
# Security. Unlike the standalone RayCluster, a RayJob's dashboard cannot stay on loopback: the KubeRay
# operator reads the job's status from the head's job API (port 8265) and the submitter pod submits the
# job there. So it listens on the pod's address, and is closed otherwise:
#   * token authentication through KubeRay (authOptions; KubeRay >= 1.6 for secretName, Ray >= 2.52):
#     the operator puts RAY_AUTH_MODE=token and RAY_AUTH_TOKEN (a secretKeyRef to gcpi-ray-token) into
#     every Ray container, the submitter and its own dashboard client, so every request to 6379, 8265
#     or 10001 without the token is refused;
#   * the head Service is a ClusterIP (no LoadBalancer or NodePort): nothing outside the cluster
#     reaches it;
#   * the NetworkPolicy below admits to the job's Ray pods only: the job's own Ray pods (our label
#     app.kubernetes.io/instance on every pod template) on Ray's ports; its submitter (the label
#     Kubernetes puts on a Job's pods, batch.kubernetes.io/job-name = the RayJob's name) and the
#     KubeRay operator's namespace on 8265. No other pod, in this namespace or any, reaches them
#     (Kubernetes >= 1.27 for that Job label and endPort, and a network plugin that enforces policies).
# Ports, every one pinned in rayStartParams (the same in each group) so that the policy can list them:
# 6379 GCS; 8265 dashboard + job API (operator, submitter; `kubectl port-forward` for you); 10001 Ray
# Client server (unused by gcpi); 8076 object manager; 8077 node manager (raylet); 8078 runtime-env
# agent; 8079 dashboard agent (gRPC); 52365 dashboard agent (HTTP); 8080 metrics; 10002-19999 Ray's
# worker processes. MLflow's 5000 is the tracking store's, behind its own policy (raycluster.yaml).
---
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata:
  name: gcpi-explore-methods
  labels: {app.kubernetes.io/part-of: gcpi, app.kubernetes.io/component: ray}
spec:
  podSelector:
    matchLabels: {app.kubernetes.io/part-of: gcpi, app.kubernetes.io/instance: gcpi-explore-methods}
  policyTypes: [Ingress]
  ingress:
    # The job's own Ray pods (head and workers, by our label), on the ports Ray listens on.
    - from:
        - podSelector:
            matchLabels: {app.kubernetes.io/part-of: gcpi, app.kubernetes.io/instance: gcpi-explore-methods}
      ports:
        - {protocol: TCP, port: 6379}
        - {protocol: TCP, port: 8265}
        - {protocol: TCP, port: 10001}
        - {protocol: TCP, port: 8076}
        - {protocol: TCP, port: 8077}
        - {protocol: TCP, port: 8078}
        - {protocol: TCP, port: 8079}
        - {protocol: TCP, port: 8080}
        - {protocol: TCP, port: 52365}
        - {protocol: TCP, port: 10002, endPort: 19999}
    # The submitter (K8sJobMode: a Kubernetes Job named like the RayJob) submits and follows the job
    # through the job API only.
    - from:
        - podSelector:
            matchLabels: {batch.kubernetes.io/job-name: gcpi-explore-methods}
      ports:
        - {protocol: TCP, port: 8265}
    # The KubeRay operator (job status): set this to the namespace it was installed in.
    - from:
        - namespaceSelector:
            matchLabels: {kubernetes.io/metadata.name: kuberay-system}
      ports:
        - {protocol: TCP, port: 8265}
---
apiVersion: ray.io/v1
kind: RayJob
metadata:
  name: gcpi-explore-methods
  labels: {app.kubernetes.io/part-of: gcpi, app.kubernetes.io/component: ray}
spec:
  # Thesis 5.1 (figures 5.1-5.6): RND, NovelD, E3B, NovelD+E3B x 3 seeds, {cpu: 2, gpu: 0.25} a trial.
  # `--address auto` joins the job's cluster (Ray sets RAY_ADDRESS for a job's driver); the sweep
  # files are in the image at /opt/gcpi/sweeps; MLFLOW_TRACKING_URI and GCPI_STORAGE come from
  # gcpi-config.
  entrypoint: gcpi sweep /opt/gcpi/sweeps/thesis/explore_methods.yaml --address auto
  submissionMode: K8sJobMode
  shutdownAfterJobFinishes: true
  ttlSecondsAfterFinished: 600
  rayClusterSpec:
    # The image's Ray (docker/Dockerfile RAY_VERSION).
    rayVersion: "2.61.0"
    authOptions:
      mode: token
      secretName: gcpi-ray-token
    enableInTreeAutoscaling: true
    autoscalerOptions:
      upscalingMode: Default
      idleTimeoutSeconds: 300
    headGroupSpec:
      serviceType: ClusterIP
      rayStartParams:
        # The pod's address, for the operator and the submitter (see Security above).
        dashboard-host: "0.0.0.0"
        num-cpus: "0"
        # Ray's ports, pinned for the NetworkPolicy (else it picks some at random); the workers' likewise.
        object-manager-port: "8076"
        node-manager-port: "8077"
        runtime-env-agent-port: "8078"
        dashboard-agent-grpc-port: "8079"
        dashboard-agent-listen-port: "52365"
        metrics-export-port: "8080"
        min-worker-port: "10002"
        max-worker-port: "19999"
      template:
        metadata:
          labels: {app.kubernetes.io/part-of: gcpi, app.kubernetes.io/component: ray,
                   app.kubernetes.io/instance: gcpi-explore-methods}
        spec:
          securityContext:
            runAsNonRoot: true
            runAsUser: 1000
            runAsGroup: 1000
            fsGroup: 1000
            seccompProfile: {type: RuntimeDefault}
          containers:
            - name: ray-head
              image: REGISTRY/gcpi:0.1.0-cuda
              envFrom:
                - configMapRef: {name: gcpi-config}
                - secretRef: {name: gcpi-s3, optional: true}
              ports:
                - {name: gcs-server, containerPort: 6379}
                - {name: dashboard, containerPort: 8265}
                - {name: client, containerPort: 10001}
              resources:
                requests: {cpu: "4", memory: 16Gi}
                limits: {cpu: "4", memory: 16Gi}
              securityContext:
                allowPrivilegeEscalation: false
                capabilities: {drop: [ALL]}
              volumeMounts:
                - {name: workdir, mountPath: /home/ray/gcpi-runs}
                - {name: dshm, mountPath: /dev/shm}
          volumes:
            - name: workdir
              emptyDir: {sizeLimit: 50Gi}
            - name: dshm
              emptyDir: {medium: Memory, sizeLimit: 4Gi}
    workerGroupSpecs:
      - groupName: gpu
        replicas: 0
        minReplicas: 0
        maxReplicas: 8
        rayStartParams:
          object-manager-port: "8076"
          node-manager-port: "8077"
          runtime-env-agent-port: "8078"
          dashboard-agent-grpc-port: "8079"
          dashboard-agent-listen-port: "52365"
          metrics-export-port: "8080"
          min-worker-port: "10002"
          max-worker-port: "19999"
        template:
          metadata:
            labels: {app.kubernetes.io/part-of: gcpi, app.kubernetes.io/component: ray,
                     app.kubernetes.io/instance: gcpi-explore-methods}
          spec:
            securityContext:
              runAsNonRoot: true
              runAsUser: 1000
              runAsGroup: 1000
              fsGroup: 1000
              seccompProfile: {type: RuntimeDefault}
            tolerations:
              - {key: nvidia.com/gpu, operator: Exists, effect: NoSchedule}
            containers:
              - name: ray-worker
                image: REGISTRY/gcpi:0.1.0-cuda
                env:
                  # Before JAX starts: trials share the GPU (fractional Ray GPUs), none may take it all.
                  - {name: XLA_PYTHON_CLIENT_PREALLOCATE, value: "false"}
                envFrom:
                  - configMapRef: {name: gcpi-config}
                  - secretRef: {name: gcpi-s3, optional: true}
                # One GPU and 8 CPUs: four of this sweep's trials.
                resources:
                  requests: {cpu: "8", memory: 48Gi, nvidia.com/gpu: 1}
                  limits: {cpu: "8", memory: 48Gi, nvidia.com/gpu: 1}
                securityContext:
                  allowPrivilegeEscalation: false
                  capabilities: {drop: [ALL]}
                volumeMounts:
                  - {name: workdir, mountPath: /home/ray/gcpi-runs}
                  - {name: dshm, mountPath: /dev/shm}
            volumes:
              - name: workdir
                emptyDir: {sizeLimit: 100Gi}
              - name: dshm
                emptyDir: {medium: Memory, sizeLimit: 16Gi}
