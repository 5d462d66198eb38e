# KubeRay RayJob: a Ray cluster of amr-ray pods that runs one experiment and goes away.
#
#   kubectl apply -f deploy/rayjob.yaml
#   kubectl get rayjob amr-ray-reacher -w
#   kubectl logs -f -l job-name=amr-ray-reacher        # the submitter tails the driver
#
# Needs the KubeRay operator v1.5.1 or later (authOptions; apiVersion ray.io/v1).
# Storage: results and Tune state go to S3, so every pod needs S3 access; here through IRSA
# on the `amr-ray` service account (annotate it with eks.amazonaws.com/role-arn).
# The entrypoint passes --start-or-resume: it starts the experiment when the results store
# holds no run under --storage/--name and continues it otherwise, so re-applying this manifest
# after a stop (or a lost cluster) picks up where the results store stands.
apiVersion: ray.io/v1
kind: RayJob
metadata:
  name: amr-ray-reacher
  labels:
    app.kubernetes.io/name: amr-ray
spec:
  entrypoint: >-
    amr-ray run /home/ray/amr-ray/tune_configs/reacher.yaml
    --storage s3://your-bucket/amr-ray --name reacher --start-or-resume
  # Read by the job supervisor and passed to the driver and every trial (values are strings).
  runtimeEnvYAML: |
    env_vars:
      RAY_JOB_STOP_SIGNAL: "SIGINT"
      RAY_JOB_STOP_WAIT_TIME_S: "120"
      TUNE_DISABLE_AUTO_CALLBACK_LOGGERS: "1"
  submissionMode: K8sJobMode
  backoffLimit: 0
  shutdownAfterJobFinishes: true
  ttlSecondsAfterFinished: 600
  rayClusterSpec:
    rayVersion: "2.61.0"
    # Ray 2.61 turns token auth on for every cluster: the operator (KubeRay >= 1.5.1)
    # creates a Secret with the token and sets RAY_AUTH_MODE/RAY_AUTH_TOKEN in the Ray pods.
    authOptions:
      mode: token
    headGroupSpec:
      rayStartParams:
        # No trial on the head: it runs the GCS, the job server and the Tune driver.
        num-cpus: "0"
        disable-usage-stats: "true"
      template:
        spec:
          serviceAccountName: amr-ray
          containers:
            - name: ray-head
              image: ghcr.io/your-org/amr-ray:0.1.0-ray2.61.0-py311-cpu
              ports:
                - containerPort: 6379
                  name: gcs-server
                - containerPort: 8265
                  name: dashboard
                - containerPort: 10001
                  name: client
              resources:
                requests:
                  cpu: "2"
                  memory: 8Gi
                limits:
                  cpu: "2"
                  memory: 8Gi
    workerGroupSpecs:
      # 12 trials per generation (10 AMR + 2 baseline), one per CPU: 3 pods x 4 CPUs.
      - groupName: cpu
        replicas: 3
        minReplicas: 3
        maxReplicas: 3
        rayStartParams:
          disable-usage-stats: "true"
        template:
          spec:
            serviceAccountName: amr-ray
            containers:
              - name: ray-worker
                image: ghcr.io/your-org/amr-ray:0.1.0-ray2.61.0-py311-cpu
                resources:
                  # KubeRay advertises the CPU limit as the pod's Ray CPUs.
                  requests:
                    cpu: "4"
                    memory: 8Gi
                  limits:
                    cpu: "4"
                    memory: 8Gi
