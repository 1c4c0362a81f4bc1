# A campaign as a Kubernetes indexed Job: `completions` shards, each pod
# runs the shard of its JOB_COMPLETION_INDEX and writes its table to a
# shared volume; the merge runs after the Job completes:
#   kubectl apply -f examples/k8s/sweep-job.yaml
#   kubectl wait --for=condition=complete job/quadapt-sweep --timeout=1h
#   kubectl apply -f examples/k8s/merge-job.yaml
# Build the image from the repository (any image with the quadapt binary
# and examples/campaigns/ at /work will do).
apiVersion: batch/v1
kind: Job
metadata:
  name: quadapt-sweep
spec:
  completionMode: Indexed
  completions: 4
  parallelism: 4
  backoffLimit: 8
  template:
    spec:
      restartPolicy: OnFailure
      containers:
        - name: sweep
          image: quadapt:latest
          workingDir: /work
          command: ["sh", "-c"]
          args:
            - >-
              quadapt sweep examples/campaigns/mc-1000.toml
              --shard "${JOB_COMPLETION_INDEX}/4"
              --out "/results/part-${JOB_COMPLETION_INDEX}.csv"
          resources:
            requests: { cpu: "2", memory: "256Mi" }
          volumeMounts:
            - { name: results, mountPath: /results }
      volumes:
        - name: results
          persistentVolumeClaim: { claimName: quadapt-results }
