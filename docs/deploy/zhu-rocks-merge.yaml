# Merges the 10 shards written by zhu-rocks-full.yaml and finishes the run (see docs/scale.md).
# Apply once job/excavo-zhu-rocks-shards is complete.
apiVersion: batch/v1
kind: Job
metadata:
  name: excavo-zhu-rocks-merge
spec:
  backoffLimit: 1
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: merge
          image: excavo:latest
          workingDir: /excavo
          command: ["sh", "-c"]
          args:
            - >-
              cargo xtask merge-runs /runs/shards/zhu-rocks-shard-*-of-10-full-* --into /runs/zhu-rocks-full &&
              cargo xtask reproduce-paper --run /runs/zhu-rocks-full
          resources:
            requests: { cpu: "2", memory: 8Gi }
          volumeMounts:
            - { name: runs, mountPath: /runs }
      volumes:
        - name: runs
          persistentVolumeClaim: { claimName: excavo-runs }
