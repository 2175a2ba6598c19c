# The world: one run of the scenario (a Job), once the recorder and ROBOTS robots are up. Its
# summary is its log: `kubectl logs job/zenform-world`. Not restarted: a second world would start
# the run over (a crashed world's run is taken over with `zenform world --resume LOG`).
apiVersion: batch/v1
kind: Job
metadata:
  name: zenform-world
  labels: {app.kubernetes.io/name: zenform, app.kubernetes.io/component: world}
spec:
  backoffLimit: 0
  template:
    metadata:
      labels: {app.kubernetes.io/name: zenform, app.kubernetes.io/component: world}
    spec:
      restartPolicy: Never
      securityContext: {runAsNonRoot: true, runAsUser: 10001, runAsGroup: 10001}
      containers:
        - name: world
          image: zenform:latest
          imagePullPolicy: IfNotPresent
          command: ["zenform"]
          args: ["world", "/opt/zenform/scenarios/uniform_circle.toml", "--robots", "9",
                 "--connect", "tcp/zenform-router:7447", "--lease-ms", "1000", "--wait-recorder",
                 "--start-timeout", "300"]
