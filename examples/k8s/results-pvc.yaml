# The volume the shards write to and the merge reads: ReadWriteMany, since
# the pods may land on different nodes (a ReadWriteOnce volume works only
# when they all share one node). The storage class is the cluster's
# default; it must offer ReadWriteMany (NFS, CephFS, EFS, Filestore...).
# A 1 000-run table is about 0.3 MB. Checked by examples/k8s/check.sh
# (schema only).
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: quadapt-results
spec:
  accessModes: ["ReadWriteMany"]
  resources:
    requests: { storage: 1Gi }
