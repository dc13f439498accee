# The shards of zhu-rocks' full collection as a Kubernetes Indexed Job (see docs/scale.md): pod i
# runs shard i/10 into the shared volume. The image is any with the repository checked out at
# /excavo and its Rust toolchain (e.g. built from rust:1.95 with `cargo build --profile ci -p xtask`).
apiVersion: batch/v1
kind: Job
metadata:
  name: excavo-zhu-rocks-shards
spec:
  completionMode: Indexed
  completions: 10
  parallelism: 10
  backoffLimit: 3
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: shard
          image: excavo:latest
          workingDir: /excavo
          command: ["sh", "-c"]
          args:
            - cargo xtask reproduce-paper zhu-rocks --profile full --shard "$JOB_COMPLETION_INDEX/10" --runs /runs/shards
          resources:
            requests: { cpu: "2", memory: 4Gi }
          volumeMounts:
            - { name: runs, mountPath: /runs }
      volumes:
        - name: runs
          persistentVolumeClaim: { claimName: excavo-runs }
