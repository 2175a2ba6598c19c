# Secure mode for zenform-robots: tls/ links and --secure /run/secrets/zenform, the Secret zenform-secure
# mounted there read-only (0440, group 10001: the image's user).
# A secure robot's slot is the one its certificate names (no --join): one pod runs slots 0-8 as one
# process each (zenform robots) and restarts a robot that dies, as docker/compose.secure.yaml does.
- op: replace
  path: /spec/template/spec/containers/0/args
  value: ["robots", "--ids", "0-8", "--restart", "on-failure", "--log-dir", "/tmp/robots.logs",
          "--connect", "tls/zenform-router:7447", "--lease-ms", "1000", "--secure", "/run/secrets/zenform"]
- op: add
  path: /spec/template/spec/containers/0/volumeMounts
  value:
    - {name: secure, mountPath: /run/secrets/zenform, readOnly: true}
- op: add
  path: /spec/template/spec/volumes
  value:
    - name: secure
      secret: {secretName: zenform-secure, defaultMode: 0440}
- op: add
  path: /spec/template/spec/securityContext/fsGroup
  value: 10001
- op: replace
  path: /spec/replicas
  value: 1
