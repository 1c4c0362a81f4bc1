# Merges the indexed Job's parts into one table, the unsharded run's byte
# for byte (refuses gaps and repeats). The parts are named one by one, so a
# stale part of an earlier, wider run on the volume is not picked up: keep
# the list equal to sweep-job.yaml's completions. What was verified and how:
# see sweep-job.yaml's header (examples/k8s/check.sh).
#   kubectl apply -f examples/k8s/merge-job.yaml
#   kubectl wait --for=condition=complete job/quadapt-sweep-merge --timeout=10m
apiVersion: batch/v1
kind: Job
metadata:
  name: quadapt-sweep-merge
spec:
  backoffLimit: 2
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: merge
          image: quadapt:latest
          command: ["quadapt", "sweep", "merge"]
          args:
            - /results/part-0.csv
            - /results/part-1.csv
            - /results/part-2.csv
            - /results/part-3.csv
            - --out
            - /results/campaign.csv
          resources:
            requests: { cpu: "100m", memory: "64Mi" }
          volumeMounts:
            - { name: results, mountPath: /results }
      volumes:
        - name: results
          persistentVolumeClaim: { claimName: quadapt-results }
