# The routers: `zenform-hub`, the one router every node's router links to, and `zenform-router`, a
# router on every node (DaemonSet). Every other pod dials `tcp/zenform-router:7447`, whose Service
# keeps the traffic on the pod's own node (internalTrafficPolicy: Local), as a router per host does
# across machines (docs/across-machines.md).
apiVersion: apps/v1
kind: Deployment
metadata:
  name: zenform-hub
  labels: {app.kubernetes.io/name: zenform, app.kubernetes.io/component: hub}
spec:
  replicas: 1
  selector:
    matchLabels: {app.kubernetes.io/name: zenform, app.kubernetes.io/component: hub}
  template:
    metadata:
      labels: {app.kubernetes.io/name: zenform, app.kubernetes.io/component: hub}
    spec:
      securityContext: {runAsNonRoot: true, runAsUser: 10001, runAsGroup: 10001}
      containers:
        - name: router
          image: zenform:latest
          imagePullPolicy: IfNotPresent
          command: ["zenform"]
          args: ["router", "--listen", "tcp/0.0.0.0:7447", "--lease-ms", "1000"]
          ports:
            - {name: zenoh, containerPort: 7447, protocol: TCP}
          readinessProbe:
            tcpSocket: {port: zenoh}
            periodSeconds: 2
---
apiVersion: v1
kind: Service
metadata:
  name: zenform-hub
  labels: {app.kubernetes.io/name: zenform, app.kubernetes.io/component: hub}
spec:
  selector: {app.kubernetes.io/name: zenform, app.kubernetes.io/component: hub}
  ports:
    - {name: zenoh, port: 7447, targetPort: zenoh, protocol: TCP}
---
apiVersion: apps/v1
kind: DaemonSet
metadata:
  name: zenform-router
  labels: {app.kubernetes.io/name: zenform, app.kubernetes.io/component: router}
spec:
  selector:
    matchLabels: {app.kubernetes.io/name: zenform, app.kubernetes.io/component: router}
  template:
    metadata:
      labels: {app.kubernetes.io/name: zenform, app.kubernetes.io/component: router}
    spec:
      securityContext: {runAsNonRoot: true, runAsUser: 10001, runAsGroup: 10001}
      containers:
        - name: router
          image: zenform:latest
          imagePullPolicy: IfNotPresent
          command: ["zenform"]
          args: ["router", "--listen", "tcp/0.0.0.0:7447", "--connect", "tcp/zenform-hub:7447", "--lease-ms", "1000"]
          ports:
            - {name: zenoh, containerPort: 7447, protocol: TCP}
          readinessProbe:
            tcpSocket: {port: zenoh}
            periodSeconds: 2
---
# A pod reaches the router of its own node: a node's pods never go through another node's router.
apiVersion: v1
kind: Service
metadata:
  name: zenform-router
  labels: {app.kubernetes.io/name: zenform, app.kubernetes.io/component: router}
spec:
  selector: {app.kubernetes.io/name: zenform, app.kubernetes.io/component: router}
  internalTrafficPolicy: Local
  ports:
    - {name: zenoh, port: 7447, targetPort: zenoh, protocol: TCP}
