# The file system every pod mounts at /shared: the sweep directory (trials write their run directories there, on
# whichever node Tune put them; a retried trial resumes from it on another) and the demonstration cache (the sweep
# driver generates the demonstrations, the trials read them). ReadWriteMany: use a storage class that offers it
# (NFS, CephFS, Filestore, EFS, Azure Files...).
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: dexsafe-shared
spec:
  accessModes: [ReadWriteMany]
  resources:
    requests:
      storage: 50Gi
