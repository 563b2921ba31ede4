# The report of the sharded run of proood-shards.yaml: `proood merge` checks that every
# shard is there once, made with one configuration and complete, and writes
# /out/run/report.json, report.md, metrics.state and merge.json. Apply it once
# `kubectl wait --for=condition=complete job/proood-shards` returns.
apiVersion: batch/v1
kind: Job
metadata:
  name: proood-merge
spec:
  backoffLimit: 1
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: proood
          image: proood:latest
          command: ["proood"]
          args: [merge, /out/run]
          resources:
            requests: { cpu: "1", memory: 4Gi }
          volumeMounts:
            - { name: data, mountPath: /data, readOnly: true }
            - { name: out, mountPath: /out }
      volumes:
        - name: data
          persistentVolumeClaim: { claimName: proood-data, readOnly: true }
        - name: out
          persistentVolumeClaim: { claimName: proood-out }
