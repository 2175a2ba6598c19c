# The robots: one process a pod, each asking the world for a free slot (--join). Scale to the
# world's robot count: `kubectl scale deployment/zenform-robots --replicas=9`. A robot that dies is
# started again and takes its slot back as the slot's next incarnation.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: zenform-robots
  labels: {app.kubernetes.io/name: zenform, app.kubernetes.io/component: robot}
spec:
  replicas: 9
  selector:
    matchLabels: {app.kubernetes.io/name: zenform, app.kubernetes.io/component: robot}
  template:
    metadata:
      labels: {app.kubernetes.io/name: zenform, app.kubernetes.io/component: robot}
    spec:
      securityContext: {runAsNonRoot: true, runAsUser: 10001, runAsGroup: 10001}
      terminationGracePeriodSeconds: 5
      containers:
        - name: robot
          image: zenform:latest
          imagePullPolicy: IfNotPresent
          command: ["zenform"]
          args: ["robot", "--join", "--connect", "tcp/zenform-router:7447", "--lease-ms", "1000"]
          resources:
            requests: {cpu: 50m, memory: 64Mi}
