# Secure mode for zenform-world: tls/ links and --secure /run/secrets/zenform, the Secret zenform-secure
# mounted there read-only (0440, group 10001: the image's user).
- op: replace
  path: /spec/template/spec/containers/0/args
  value: ["world", "/opt/zenform/scenarios/uniform_circle.toml", "--robots", "9",
          "--connect", "tls/zenform-router:7447", "--lease-ms", "1000", "--secure", "/run/secrets/zenform",
          "--wait-recorder", "--start-timeout", "300"]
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
