# Merges the indexed Job's parts into one table (refuses gaps and repeats).
apiVersion: batch/v1
kind: Job
metadata:
  name: quadapt-sweep-merge
spec:
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: merge
          image: quadapt:latest
          command: ["sh", "-c", "quadapt sweep merge /results/part-*.csv --out /results/campaign.csv"]
          volumeMounts:
            - { name: results, mountPath: /results }
      volumes:
        - name: results
          persistentVolumeClaim: { claimName: quadapt-results }
