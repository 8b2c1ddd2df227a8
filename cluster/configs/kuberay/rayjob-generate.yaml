# `farm generate` of the pre-training recipe on the RayCluster of raycluster.yaml:
#   kubectl create -f cluster/configs/kuberay/rayjob-generate.yaml
# The entrypoint runs on the head, where the datasets volume is mounted. Re-submitting the job
# continues where the last run stopped (generation resumes from the manifests on the volume).
apiVersion: ray.io/v1
kind: RayJob
metadata:
  generateName: hpt-farm-generate-
spec:
  clusterSelector:
    ray.io/cluster: hpt-farm
  entrypoint: >-
    cd /opt/hpt-farm && .venv/bin/farm generate --recipe recipes/pretrain.yaml
    --workers 16 --no-progress --out /data/datasets/pretrain
