# Secure mode: the manifests of deploy/kubernetes with mutual TLS, passwords and access rules from
# the Secret zenform-secure, made from a DIR of `zenform secure init` (../README.md):
#
#   zenform secure init sec/ --robots 9 --hosts zenform-router,zenform-hub
#   mv sec/ca.key ~/zenform-ca.key          # the CA's key stays off the cluster
#   kubectl create secret generic zenform-secure --from-file=sec/
#   kubectl apply -k deploy/kubernetes/secure
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - ../base
patches:
  - {path: hub.yaml, target: {group: apps, version: v1, kind: Deployment, name: zenform-hub}}
  - {path: router.yaml, target: {group: apps, version: v1, kind: DaemonSet, name: zenform-router}}
  - {path: recorder.yaml, target: {group: apps, version: v1, kind: StatefulSet, name: zenform-recorder}}
  - {path: world.yaml, target: {group: batch, version: v1, kind: Job, name: zenform-world}}
  - {path: robots.yaml, target: {group: apps, version: v1, kind: Deployment, name: zenform-robots}}
