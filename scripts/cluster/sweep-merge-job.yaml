# After every pod of bess-sweep has succeeded: check the pieces and write sweep.json.
apiVersion: batch/v1
kind: Job
metadata:
  name: bess-sweep-merge
spec:
  backoffLimit: 0
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: merge
          image: bess-trainer:latest
          workingDir: /repo
          command: ["/bin/bash", "-c"]
          args:
            - MERGE=1 OUT=/out exec scripts/cluster/sweep.slurm
          volumeMounts:
            - { name: out, mountPath: /out }
      volumes:
        - name: out
          persistentVolumeClaim: { claimName: bess-sweep-out }
