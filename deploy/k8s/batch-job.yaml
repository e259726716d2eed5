# A regression set on Kubernetes: an Indexed Job runs the manifest as 4 shards
# (JOB_COMPLETION_INDEX 0..3 in the pods), then a report Job waits for the 4 shard
# markers and writes the report. See README, "Many recordings".
#
#   kubectl apply -f deploy/k8s/batch-job.yaml
#   kubectl wait --for=condition=complete job/stereoservo-report --timeout=6h
#   kubectl logs job/stereoservo-report
#
# Assumptions to adapt: the image (built from this repository, `stereoservo` on its
# PATH), and one ReadWriteMany volume `stereoservo-data` holding the recordings and the
# manifest under /data/sets, the results going to /data/results/<run>. Recordings'
# relative paths in the manifest are relative to the manifest's folder.
#
# Shards: STEREOSERVO_SHARD_COUNT must equal `completions` (Kubernetes does not pass
# the completion count to the pod). A pod that is preempted is re-run (podFailurePolicy
# ignores disruptions) and redoes only the recordings without a summary.json. Exit 1
# (some recordings failed; their error.txt says why) fails that index without retrying
# it; exit 2 (bad manifest or arguments) fails the whole Job.
apiVersion: batch/v1
kind: Job
metadata:
  name: stereoservo-batch
spec:
  completionMode: Indexed
  completions: 4
  parallelism: 4
  backoffLimitPerIndex: 3
  podFailurePolicy:
    rules:
      - action: Ignore
        onPodConditions:
          - type: DisruptionTarget
      - action: FailJob
        onExitCodes:
          containerName: batch
          operator: In
          values: [2]
      - action: FailIndex
        onExitCodes:
          containerName: batch
          operator: In
          values: [1]
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: batch
          image: ghcr.io/example/stereoservo:latest
          command: ["stereoservo"]
          args:
            - batch
            - /data/sets/regression.csv
            - --out
            - /data/results/current
            - --jobs
            - "2"
          env:
            - name: STEREOSERVO_SHARD_COUNT
              value: "4"
          resources:
            requests:
              cpu: "2"
              memory: 1Gi
            limits:
              memory: 2Gi
          volumeMounts:
            - name: data
              mountPath: /data
      volumes:
        - name: data
          persistentVolumeClaim:
            claimName: stereoservo-data
---
# The final report: waits until all 4 shards have left their marker
# (/data/results/current/.shard-I-of-4.json, written when a shard has gone through its
# recordings, whether or not some failed), then compares with the baseline run.
apiVersion: batch/v1
kind: Job
metadata:
  name: stereoservo-report
spec:
  backoffLimit: 0
  template:
    spec:
      restartPolicy: Never
      initContainers:
        - name: wait-for-shards
          image: busybox:1.36
          command:
            - sh
            - -c
            - until [ "$(ls /data/results/current/.shard-*-of-4.json 2>/dev/null | wc -l)" -ge 4 ]; do sleep 15; done
          volumeMounts:
            - name: data
              mountPath: /data
      containers:
        - name: report
          image: ghcr.io/example/stereoservo:latest
          command: ["stereoservo"]
          args:
            - report
            - /data/results/current
            - --baseline
            - /data/results/baseline
            - --json
            - /data/results/current/report.json
            - --markdown
            - /data/results/current/report.md
          volumeMounts:
            - name: data
              mountPath: /data
      volumes:
        - name: data
          persistentVolumeClaim:
            claimName: stereoservo-data
