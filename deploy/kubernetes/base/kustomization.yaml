# zenform on Kubernetes: `kubectl apply -k deploy/kubernetes/base` (../README.md). The image every pod
# runs is `zenform:latest`; a registry's: `kustomize edit set image zenform=registry.example.org/zenform:0.1`
# or an `images:` entry below. Secure mode is the overlay ../secure.
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
labels:
  - pairs: {app.kubernetes.io/part-of: zenform}
resources:
  - router.yaml
  - recorder.yaml
  - world.yaml
  - robots.yaml
