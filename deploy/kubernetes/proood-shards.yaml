# A sharded `proood run` as a Kubernetes Indexed Job: pod i runs shard i of 8
# (JOB_COMPLETION_INDEX, set by Kubernetes, and JOB_COMPLETION_COUNT below, which must equal
# `completions`). A pod that fails is retried for its own index only and resumes the
# frames its earlier try completed (--resume). When the Job is complete, apply
# proood-merge.yaml. Volumes: README.md.
apiVersion: batch/v1
kind: Job
metadata:
  name: proood-shards
spec:
  completionMode: Indexed
  completions: 8
  parallelism: 8
  backoffLimitPerIndex: 3
  maxFailedIndexes: 8
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: proood
          image: proood:latest
          command: ["proood"]
          args:
            - run
            - /config/pipeline.toml
            - --data
            - /data/semantic-kitti
            - --sequences
            - "08"
            - --out
            - /out/run
            - --shard
            - auto
            - --resume
          env:
            - name: JOB_COMPLETION_COUNT
              value: "8"
          resources:
            requests:
              cpu: "8"
              memory: 8Gi
            limits:
              memory: 12Gi
          volumeMounts:
            - { name: data, mountPath: /data, readOnly: true }
            - { name: out, mountPath: /out }
            - { name: config, mountPath: /config, readOnly: true }
            # The stages' queues are shared memory: give the pod a /dev/shm of its own.
            - { name: shm, mountPath: /dev/shm }
      volumes:
        - name: data
          persistentVolumeClaim: { claimName: proood-data, readOnly: true }
        - name: out
          persistentVolumeClaim: { claimName: proood-out }
        - name: config
          configMap: { name: proood-pipeline }
        - name: shm
          emptyDir: { medium: Memory, sizeLimit: 4Gi }
