# The farm's Ray cluster on Kubernetes (KubeRay operator 1.7, Ray 2.61 from the project's image):
#   docker build -t hpt-farm:0.1.0 .          (then load or push it where the cluster pulls from)
#   kubectl apply -f cluster/configs/kuberay/raycluster.yaml
# docs/cluster.md, "KubeRay", walks through it. Datasets go to the volume below, mounted on the
# head: the driver (the RayJob's entrypoint, or `kubectl exec` on the head) writes them.
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: hpt-farm-datasets
spec:
  accessModes: [ReadWriteOnce]
  resources:
    requests:
      storage: 500Gi
---
apiVersion: ray.io/v1
kind: RayCluster
metadata:
  name: hpt-farm
spec:
  rayVersion: "2.61.0"   # the ray of requirements.lock, which the image runs
  # The operator makes a token Secret and gives it to every pod (RAY_AUTH_TOKEN); clients outside
  # the cluster need it too (docs/cluster.md, Network exposure and authentication).
  authOptions:
    mode: token
  headGroupSpec:
    rayStartParams:
      # No simulator actors on the head: its cores are the driver's, which writes the shards.
      num-cpus: "0"
      # cluster.LOCAL_SYSTEM_CONFIG, for the whole cluster (docs/cluster.md, Results inline).
      system-config: '''{"max_direct_call_object_size": 8388608, "worker_niceness": 0}'''
    template:
      spec:
        containers:
          - name: ray-head
            image: hpt-farm:0.1.0
            imagePullPolicy: IfNotPresent
            ports:
              - {containerPort: 6379, name: gcs-server}
              - {containerPort: 8265, name: dashboard}
            resources:
              requests: {cpu: "4", memory: 16Gi}
              limits: {cpu: "4", memory: 16Gi}
            volumeMounts:
              - {name: datasets, mountPath: /data}
              - {name: shm, mountPath: /dev/shm}
        volumes:
          - name: datasets
            persistentVolumeClaim: {claimName: hpt-farm-datasets}
          - name: shm
            emptyDir: {medium: Memory}
  workerGroupSpecs:
    # Simulation: one simulator actor per CPU, rendered on the CPU (Mesa).
    - groupName: sim
      replicas: 2
      minReplicas: 0
      maxReplicas: 16
      rayStartParams: {}
      template:
        spec:
          containers:
            - name: ray-worker
              image: hpt-farm:0.1.0
              imagePullPolicy: IfNotPresent
              resources:
                requests: {cpu: "8", memory: 16Gi}
                limits: {cpu: "8", memory: 16Gi}
              volumeMounts:
                - {name: shm, mountPath: /dev/shm}
          volumes:
            - name: shm
              emptyDir: {medium: Memory}
    # Training and GPU policy servers: scale it up when needed
    # (kubectl patch raycluster hpt-farm --type json -p '[{"op": "replace", "path": "/spec/workerGroupSpecs/1/replicas", "value": 1}]').
    - groupName: gpu
      replicas: 0
      minReplicas: 0
      maxReplicas: 4
      rayStartParams: {}
      template:
        spec:
          containers:
            - name: ray-worker
              image: hpt-farm:0.1.0
              imagePullPolicy: IfNotPresent
              resources:
                requests: {cpu: "4", memory: 32Gi, nvidia.com/gpu: "1"}
                limits: {cpu: "4", memory: 32Gi, nvidia.com/gpu: "1"}
              volumeMounts:
                - {name: shm, mountPath: /dev/shm}
          volumes:
            - name: shm
              emptyDir: {medium: Memory}
