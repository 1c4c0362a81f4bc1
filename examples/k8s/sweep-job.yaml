# A campaign as a Kubernetes indexed Job: `completions` shards, each pod
# runs the shard of its JOB_COMPLETION_INDEX and writes its table to a
# shared volume; the merge runs after the Job completes:
#   kubectl apply -f examples/k8s/results-pvc.yaml
#   kubectl apply -f examples/k8s/sweep-job.yaml
#   kubectl wait --for=condition=complete job/quadapt-sweep --timeout=1h
#   kubectl apply -f examples/k8s/merge-job.yaml
# The image: any image with the quadapt binary on PATH and the repository's
# examples/ under /work (none is published; build one from the repository).
# Each pod asks for one CPU, which any node can give (a request for more
# than a node's allocatable CPU leaves the pod Pending for ever), and runs
# as many threads as it asked for (QUADAPT_THREADS, from the request).
# For more CPUs per shard raise requests.cpu; the threads follow.
# Keep completions and the N of --shard "$JOB_COMPLETION_INDEX/N" equal.
#
# Verified here (examples/k8s/check.sh, no cluster): both files and
# results-pvc.yaml pass kubernetes-validate --strict (PyPI, the API's JSON
# schemas) for Kubernetes 1.25 and 1.37; the completions, --shard N and
# the merge's part list agree; the container's command is run locally as
# written, once per index with JOB_COMPLETION_INDEX set (/results mapped to
# a temporary directory), then the merge's, and the merged table equals
# the unsharded `quadapt sweep` byte for byte. Not verified: a real
# cluster, an image, the volume's sharing between pods, the scheduler.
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
          env:
            - name: QUADAPT_THREADS
              valueFrom:
                resourceFieldRef: { containerName: sweep, resource: requests.cpu, divisor: "1" }
          command: ["sh", "-c"]
          args:
            - >-
              quadapt sweep examples/campaigns/mc-1000.toml
              --shard "${JOB_COMPLETION_INDEX}/4"
              --threads "${QUADAPT_THREADS}"
              --out "/results/part-${JOB_COMPLETION_INDEX}.csv"
          resources:
            requests: { cpu: "1", memory: "128Mi" }
          volumeMounts:
            - { name: results, mountPath: /results }
      volumes:
        - name: results
          persistentVolumeClaim: { claimName: quadapt-results }
