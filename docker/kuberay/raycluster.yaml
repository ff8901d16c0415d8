# gcpi on Kubernetes with KubeRay: the namespace's tracking store (Postgres + an `mlflow server`) and a
# long-lived, autoscaling Ray cluster (a CPU head, GPU workers from 0 to 8) to run sweeps on.
# docker/kuberay/rayjob.yaml runs one sweep on a cluster of its own and uses the tracking store below.
#
#   kubectl -n gcpi apply -f docker/kuberay/raycluster.yaml                                    # all
#   kubectl -n gcpi apply -f docker/kuberay/raycluster.yaml -l app.kubernetes.io/component=tracking  # store only
#
# Replace REGISTRY with the registry your nodes pull docker/Dockerfile's GPU image from, and
# YOUR-BUCKET with the bucket (s3://, or gs:// with its credentials) for Ray storage and artifacts.
# Needs: KubeRay >= 1.1 (ray.io/v1), Ray >= 2.52 in the image (token authentication), the NVIDIA
# device plugin on the GPU nodes. Secrets are created beforehand, never written here:
#   gcpi-ray-token  key auth_token  Ray's token (every Ray container, the autoscaler, your own client)
#   gcpi-postgres   key password    the tracking database's password
#   gcpi-s3         AWS_ACCESS_KEY_ID, AWS_SECRET_ACCESS_KEY (optional: leave it out where the nodes'
#                   or pods' cloud identity, e.g. EKS IRSA, grants the bucket)
#
# Exposure: no Service here is a LoadBalancer or NodePort, so nothing is reachable from outside the
# cluster; NetworkPolicies (enforced where the cluster's network plugin supports them) admit only gcpi's
# own pods. The Ray dashboard listens on the head pod's 127.0.0.1 only and MLflow behind a ClusterIP
# Service: reach either with `kubectl port-forward`, which ends on 127.0.0.1 of your machine.
# Ports: 6379 GCS (Ray's control plane: workers, the autoscaler and drivers connect here); 8265
# dashboard and job submission API (head's loopback only here); 10001 Ray Client server
# (token-checked; gcpi does not use it); 52365 dashboard agent (the probes' raylet health);
# 8080 metrics export; 5000 MLflow (REST API and UI); 5432 Postgres (MLflow only).
---
apiVersion: v1
kind: ConfigMap
metadata:
  name: gcpi-config
  labels: {app.kubernetes.io/part-of: gcpi, app.kubernetes.io/component: tracking}
data:
  # What gcpi reads (gcpi/platform/services/workdir.py): the tracking store and the Ray storage. A trial gets
  # both from its driver; every gcpi pod loads them so `gcpi ledger` works there too.
  MLFLOW_TRACKING_URI: http://gcpi-mlflow:5000
  GCPI_STORAGE: s3://YOUR-BUCKET/gcpi
---
apiVersion: v1
kind: Service
metadata:
  name: gcpi-postgres
  labels: {app.kubernetes.io/part-of: gcpi, app.kubernetes.io/component: tracking}
spec:
  type: ClusterIP
  selector: {app.kubernetes.io/part-of: gcpi, app.kubernetes.io/name: postgres}
  ports:
    - {name: postgres, port: 5432, targetPort: 5432}
---
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: gcpi-postgres
  labels: {app.kubernetes.io/part-of: gcpi, app.kubernetes.io/component: tracking}
spec:
  serviceName: gcpi-postgres
  replicas: 1
  selector:
    matchLabels: {app.kubernetes.io/part-of: gcpi, app.kubernetes.io/name: postgres}
  template:
    metadata:
      labels: {app.kubernetes.io/part-of: gcpi, app.kubernetes.io/component: tracking,
               app.kubernetes.io/name: postgres}
    spec:
      securityContext:
        runAsNonRoot: true
        runAsUser: 999
        runAsGroup: 999
        fsGroup: 999
        seccompProfile: {type: RuntimeDefault}
      containers:
        - name: postgres
          image: postgres:17.5-bookworm
          env:
            - {name: POSTGRES_USER, value: mlflow}
            - {name: POSTGRES_DB, value: mlflow}
            - name: POSTGRES_PASSWORD
              valueFrom: {secretKeyRef: {name: gcpi-postgres, key: password}}
            - {name: PGDATA, value: /var/lib/postgresql/data/pgdata}
          ports:
            - {name: postgres, containerPort: 5432}
          readinessProbe:
            exec: {command: [pg_isready, -U, mlflow, -d, mlflow]}
            periodSeconds: 10
          resources:
            requests: {cpu: "1", memory: 2Gi}
            limits: {cpu: "2", memory: 4Gi}
          securityContext:
            allowPrivilegeEscalation: false
            capabilities: {drop: [ALL]}
          volumeMounts:
            - {name: data, mountPath: /var/lib/postgresql/data}
  volumeClaimTemplates:
    - metadata: {name: data}
      spec:
        accessModes: [ReadWriteOnce]
        resources: {requests: {storage: 20Gi}}
---
apiVersion: v1
kind: Service
metadata:
  name: gcpi-mlflow
  labels: {app.kubernetes.io/part-of: gcpi, app.kubernetes.io/component: tracking}
spec:
  type: ClusterIP
  selector: {app.kubernetes.io/part-of: gcpi, app.kubernetes.io/name: mlflow}
  ports:
    - {name: mlflow, port: 5000, targetPort: 5000}
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: gcpi-mlflow
  labels: {app.kubernetes.io/part-of: gcpi, app.kubernetes.io/component: tracking}
spec:
  replicas: 1
  selector:
    matchLabels: {app.kubernetes.io/part-of: gcpi, app.kubernetes.io/name: mlflow}
  template:
    metadata:
      labels: {app.kubernetes.io/part-of: gcpi, app.kubernetes.io/component: tracking,
               app.kubernetes.io/name: mlflow}
    spec:
      securityContext:
        runAsNonRoot: true
        runAsUser: 1000
        runAsGroup: 1000
        seccompProfile: {type: RuntimeDefault}
      containers:
        - name: mlflow
          image: REGISTRY/gcpi:0.1.0-cuda
          # The run data in Postgres, the artifacts proxied to the bucket (trials upload through this
          # server, so they need no bucket credentials for MLflow). It binds the pod's addresses
          # because the trials reach it through the Service; --allowed-hosts lists the names they and
          # a port-forward use (MLflow refuses other Host headers: DNS rebinding).
          command:
            - mlflow
            - server
            - --host=0.0.0.0
            - --port=5000
            - --workers=4
            - --artifacts-destination=$(GCPI_STORAGE)/mlflow-artifacts
            - --allowed-hosts=gcpi-mlflow,gcpi-mlflow:5000,gcpi-mlflow.*,localhost,localhost:*,127.0.0.1,127.0.0.1:*
          env:
            - name: POSTGRES_PASSWORD
              valueFrom: {secretKeyRef: {name: gcpi-postgres, key: password}}
            # Read by `mlflow server`; the password comes from the Secret above (generate it as hex:
            # it goes into a URI unescaped).
            - {name: MLFLOW_BACKEND_STORE_URI, value: "postgresql://mlflow:$(POSTGRES_PASSWORD)@gcpi-postgres:5432/mlflow"}
            - {name: MLFLOW_SERVER_ENABLE_JOB_EXECUTION, value: "false"}
            - name: GCPI_STORAGE
              valueFrom: {configMapKeyRef: {name: gcpi-config, key: GCPI_STORAGE}}
          envFrom:
            - secretRef: {name: gcpi-s3, optional: true}
          ports:
            - {name: mlflow, containerPort: 5000}
          readinessProbe:
            httpGet: {path: /health, port: 5000}
            periodSeconds: 10
          resources:
            requests: {cpu: "1", memory: 2Gi}
            limits: {cpu: "2", memory: 4Gi}
          securityContext:
            allowPrivilegeEscalation: false
            capabilities: {drop: [ALL]}
---
# Postgres takes connections from the MLflow server only.
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata:
  name: gcpi-postgres
  labels: {app.kubernetes.io/part-of: gcpi, app.kubernetes.io/component: tracking}
spec:
  podSelector:
    matchLabels: {app.kubernetes.io/part-of: gcpi, app.kubernetes.io/name: postgres}
  policyTypes: [Ingress]
  ingress:
    - from:
        - podSelector:
            matchLabels: {app.kubernetes.io/part-of: gcpi, app.kubernetes.io/name: mlflow}
      ports:
        - {protocol: TCP, port: 5432}
---
# MLflow takes connections from gcpi's pods (trials, drivers) in this namespace only.
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata:
  name: gcpi-mlflow
  labels: {app.kubernetes.io/part-of: gcpi, app.kubernetes.io/component: tracking}
spec:
  podSelector:
    matchLabels: {app.kubernetes.io/part-of: gcpi, app.kubernetes.io/name: mlflow}
  policyTypes: [Ingress]
  ingress:
    - from:
        - podSelector:
            matchLabels: {app.kubernetes.io/part-of: gcpi}
      ports:
        - {protocol: TCP, port: 5000}
---
# The Ray pods of this cluster talk to each other on many ports (GCS, object manager, workers);
# nothing else in or outside the namespace may reach them.
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata:
  name: gcpi-ray
  labels: {app.kubernetes.io/part-of: gcpi, app.kubernetes.io/component: ray}
spec:
  podSelector:
    matchLabels: {app.kubernetes.io/part-of: gcpi, app.kubernetes.io/instance: gcpi}
  policyTypes: [Ingress]
  ingress:
    - from:
        - podSelector:
            matchLabels: {app.kubernetes.io/part-of: gcpi, app.kubernetes.io/instance: gcpi}
---
apiVersion: ray.io/v1
kind: RayCluster
metadata:
  name: gcpi
  labels: {app.kubernetes.io/part-of: gcpi, app.kubernetes.io/component: ray}
spec:
  # The image's Ray (docker/Dockerfile RAY_VERSION).
  rayVersion: "2.61.0"
  enableInTreeAutoscaling: true
  autoscalerOptions:
    upscalingMode: Default
    idleTimeoutSeconds: 600
    # The autoscaler sidecar talks to the GCS like any Ray process: it needs the token too.
    env:
      - {name: RAY_AUTH_MODE, value: token}
      - name: RAY_AUTH_TOKEN
        valueFrom: {secretKeyRef: {name: gcpi-ray-token, key: auth_token}}
  headGroupSpec:
    serviceType: ClusterIP
    rayStartParams:
      # The dashboard and its job API on the pod's loopback: `kubectl port-forward` reaches it.
      dashboard-host: "127.0.0.1"
      # No trial on the head: it keeps the driver and the autoscaler responsive.
      num-cpus: "0"
    template:
      metadata:
        labels: {app.kubernetes.io/part-of: gcpi, app.kubernetes.io/component: ray,
                 app.kubernetes.io/instance: gcpi}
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
            env:
              - {name: RAY_AUTH_MODE, value: token}
              - name: RAY_AUTH_TOKEN
                valueFrom: {secretKeyRef: {name: gcpi-ray-token, key: auth_token}}
            envFrom:
              - configMapRef: {name: gcpi-config}
              - secretRef: {name: gcpi-s3, optional: true}
            ports:
              - {name: gcs-server, containerPort: 6379}
              - {name: dashboard, containerPort: 8265}
              - {name: client, containerPort: 10001}
            # Probes inside the pod (the dashboard is on loopback, so an HTTP probe from the kubelet
            # could not reach it): the raylet's and the GCS's health, as KubeRay's own probes ask.
            readinessProbe:
              exec:
                command: [bash, -c, "wget -T 4 -q -O- http://localhost:52365/api/local_raylet_healthz | grep success && wget -T 4 -q -O- http://localhost:8265/api/gcs_healthz | grep success"]
              initialDelaySeconds: 10
              periodSeconds: 10
              timeoutSeconds: 10
              failureThreshold: 10
            livenessProbe:
              exec:
                command: [bash, -c, "wget -T 4 -q -O- http://localhost:52365/api/local_raylet_healthz | grep success && wget -T 4 -q -O- http://localhost:8265/api/gcs_healthz | grep success"]
              initialDelaySeconds: 30
              periodSeconds: 10
              timeoutSeconds: 10
              failureThreshold: 120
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
      rayStartParams: {}
      template:
        metadata:
          labels: {app.kubernetes.io/part-of: gcpi, app.kubernetes.io/component: ray,
                   app.kubernetes.io/instance: gcpi}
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
                - {name: RAY_AUTH_MODE, value: token}
                - name: RAY_AUTH_TOKEN
                  valueFrom: {secretKeyRef: {name: gcpi-ray-token, key: auth_token}}
                # Before JAX starts: trials share the GPU (fractional Ray GPUs), none may take it all.
                - {name: XLA_PYTHON_CLIENT_PREALLOCATE, value: "false"}
              envFrom:
                - configMapRef: {name: gcpi-config}
                - secretRef: {name: gcpi-s3, optional: true}
              readinessProbe:
                exec:
                  command: [bash, -c, "wget -T 4 -q -O- http://localhost:52365/api/local_raylet_healthz | grep success"]
                initialDelaySeconds: 10
                periodSeconds: 10
                timeoutSeconds: 10
                failureThreshold: 10
              livenessProbe:
                exec:
                  command: [bash, -c, "wget -T 4 -q -O- http://localhost:52365/api/local_raylet_healthz | grep success"]
                initialDelaySeconds: 30
                periodSeconds: 10
                timeoutSeconds: 10
                failureThreshold: 120
              # One GPU and 8 CPUs: four trials of {cpu: 2, gpu: 0.25} (sweeps/thesis/explore_methods.yaml).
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
            # Node-local scratch: datasets downloaded from the storage (hash-checked), the JAX cache.
            - name: workdir
              emptyDir: {sizeLimit: 100Gi}
            - name: dshm
              emptyDir: {medium: Memory, sizeLimit: 16Gi}
