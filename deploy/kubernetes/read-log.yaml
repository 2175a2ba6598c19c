# A look at the recorded log, once the recorder has closed it
# (`kubectl scale statefulset/zenform-recorder --replicas=0`): `zenform info` on the recorder's claim.
#   kubectl apply -f deploy/kubernetes/read-log.yaml && kubectl logs -f pod/zenform-read-log
#   kubectl delete pod/zenform-read-log
# Not part of the kustomizations: it runs once, after a run.
apiVersion: v1
kind: Pod
metadata:
  name: zenform-read-log
  labels: {app.kubernetes.io/name: zenform, app.kubernetes.io/component: read-log}
spec:
  restartPolicy: Never
  securityContext: {runAsNonRoot: true, runAsUser: 10001, runAsGroup: 10001, fsGroup: 10001}
  containers:
    - name: info
      image: zenform:latest
      imagePullPolicy: IfNotPresent
      command: ["zenform"]
      args: ["info", "/data/run.mcap"]
      volumeMounts:
        - {name: runs, mountPath: /data, readOnly: true}
  volumes:
    - name: runs
      persistentVolumeClaim: {claimName: runs-zenform-recorder-0, readOnly: true}
