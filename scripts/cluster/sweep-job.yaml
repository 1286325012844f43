# The algorithm comparison as a Kubernetes Indexed Job: pod I runs shard I of N (N =
# completions) of the same sweep, then a second Job merges. The image holds the repository
# with the trainer built (`cargo build --release -p bess-trainer`; see Dockerfile beside this
# file); the volume `bess-sweep-out` (ReadWriteMany) collects every pod's pieces.
#
#   kubectl apply -f scripts/cluster/sweep-job.yaml
#   kubectl wait --for=condition=complete job/bess-sweep --timeout=2h
#   kubectl apply -f scripts/cluster/sweep-merge-job.yaml
apiVersion: batch/v1
kind: Job
metadata:
  name: bess-sweep
spec:
  completionMode: Indexed
  completions: 15
  parallelism: 15
  backoffLimitPerIndex: 2
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: shard
          image: bess-trainer:latest
          workingDir: /repo
          command: ["/bin/bash", "-c"]
          # The same script as the Slurm array, with Kubernetes' index for Slurm's.
          args:
            - SLURM_ARRAY_TASK_ID=$JOB_COMPLETION_INDEX SHARDS=15 OUT=/out exec scripts/cluster/sweep.slurm
          resources:
            requests: { cpu: "1", memory: 2Gi }
            limits: { cpu: "1", memory: 2Gi }
          volumeMounts:
            - { name: out, mountPath: /out }
      volumes:
        - name: out
          persistentVolumeClaim: { claimName: bess-sweep-out }
