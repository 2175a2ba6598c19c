# The recorder: every message of the swarm to /data/run.mcap, on a volume of its own
# (volumeClaimTemplates: the claim `runs-zenform-recorder-0` outlives the pod). fsGroup makes the
# volume writable by the image's user (uid 10001). Stop it to close the file:
# `kubectl scale statefulset/zenform-recorder --replicas=0` (../README.md).
apiVersion: v1
kind: Service
metadata:
  name: zenform-recorder
  labels: {app.kubernetes.io/name: zenform, app.kubernetes.io/component: recorder}
spec:
  clusterIP: None  # the StatefulSet's governing Service: a stable name, no traffic
  selector: {app.kubernetes.io/name: zenform, app.kubernetes.io/component: recorder}
---
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: zenform-recorder
  labels: {app.kubernetes.io/name: zenform, app.kubernetes.io/component: recorder}
spec:
  serviceName: zenform-recorder
  replicas: 1
  selector:
    matchLabels: {app.kubernetes.io/name: zenform, app.kubernetes.io/component: recorder}
  template:
    metadata:
      labels: {app.kubernetes.io/name: zenform, app.kubernetes.io/component: recorder}
    spec:
      securityContext: {runAsNonRoot: true, runAsUser: 10001, runAsGroup: 10001, fsGroup: 10001}
      terminationGracePeriodSeconds: 30  # time to finish the MCAP file
      containers:
        - name: recorder
          image: zenform:latest
          imagePullPolicy: IfNotPresent
          command: ["zenform"]
          # --keep-existing: a restarted pod records to /data/run.restart-1.mcap, ... beside what the
          # one before wrote, never over it (`zenform info /data` reads them as one run).
          args: ["record", "--connect", "tcp/zenform-router:7447", "--lease-ms", "1000", "-o", "/data/run.mcap",
                 "--keep-existing"]
          volumeMounts:
            - {name: runs, mountPath: /data}
  volumeClaimTemplates:
    - metadata:
        name: runs
      spec:
        accessModes: ["ReadWriteOnce"]
        resources:
          requests: {storage: 1Gi}
