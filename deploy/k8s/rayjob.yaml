# A sweep as a Ray job on the RayCluster of raycluster.yaml (clusterSelector): `dexsafe sweep` on a sweep file of
# configs/sweeps (the image ships them: a name is enough), its sweep directory on the shared volume.
# If the job stops before the sweep is done, continue it with the same job and this entrypoint instead:
#   dexsafe sweep --resume /shared/sweeps/exp1 --no-progress
#
#   kubectl apply -f deploy/k8s/rayjob.yaml && kubectl logs -f job/dexsafe-exp1
apiVersion: ray.io/v1
kind: RayJob
metadata:
  name: dexsafe-exp1
spec:
  clusterSelector:
    ray.io/cluster: dexsafe
  entrypoint: dexsafe sweep exp1 --out /shared/sweeps/exp1 --no-progress
  # A restarted driver would find its sweep directory taken (`--out` must be new): resume it instead, as above.
  backoffLimit: 0
  submissionMode: K8sJobMode
