# vcp on Kubernetes: a coordinator StatefulSet with a persistent volume, workers as a
# Deployment, both probed on grpc.health.v1 (served without a token).
#   kubectl create namespace vcp
#   kubectl -n vcp create secret generic vcp-token --from-literal=token="$(head -c 32 /dev/urandom | base64)"
#   kubectl -n vcp apply -f deploy/kubernetes/vcp.yaml
#   kubectl -n vcp scale deployment/vcp-worker --replicas=8
#   kubectl -n vcp port-forward svc/vcp-coordinator 7878:7878   # then: vcp submit ... from here
# Kubernetes' native gRPC probes speak plain HTTP/2: with --tls-cert on the coordinator, switch
# the probes to `tcpSocket` (or run an exec probe with `vcp workers --tls-ca ...`).
apiVersion: v1
kind: Service
metadata:
  name: vcp-coordinator
  labels: {app: vcp, role: coordinator}
spec:
  selector: {app: vcp, role: coordinator}
  ports:
    - name: grpc
      port: 7878
      targetPort: grpc
---
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: vcp-coordinator
spec:
  serviceName: vcp-coordinator
  replicas: 1                      # exactly one: it is the single source of truth
  selector:
    matchLabels: {app: vcp, role: coordinator}
  template:
    metadata:
      labels: {app: vcp, role: coordinator}
    spec:
      # The UID/GID the image pins (deploy/Dockerfile, VCP_UID); fsGroup makes the volume its.
      securityContext: {runAsNonRoot: true, runAsUser: 10001, runAsGroup: 10001, fsGroup: 10001}
      containers:
        - name: coordinator
          # Built from deploy/Dockerfile and pushed to your registry under this tag (prefix it
          # with the registry's name); a fixed tag, so IfNotPresent never runs a stale image.
          image: vcp:0.1.0
          imagePullPolicy: IfNotPresent
          args: ["coordinator", "--listen", "0.0.0.0:7878", "--data-dir", "/data",
                 "--token-file", "/etc/vcp/token"]
          env:
            - {name: RUST_LOG, value: info}
          ports:
            - {name: grpc, containerPort: 7878}
          readinessProbe:
            grpc: {port: 7878}
            periodSeconds: 5
          livenessProbe:
            grpc: {port: 7878}
            periodSeconds: 10
            failureThreshold: 6
          volumeMounts:
            - {name: data, mountPath: /data}
            - {name: token, mountPath: /etc/vcp, readOnly: true}
          resources:
            requests: {cpu: 500m, memory: 512Mi}
      volumes:
        - name: token
          secret: {secretName: vcp-token}
  volumeClaimTemplates:
    - metadata:
        name: data
      spec:
        accessModes: [ReadWriteOnce]
        resources:
          requests: {storage: 10Gi}
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: vcp-worker
spec:
  replicas: 2
  selector:
    matchLabels: {app: vcp, role: worker}
  template:
    metadata:
      labels: {app: vcp, role: worker}
    spec:
      securityContext: {runAsNonRoot: true, runAsUser: 10001, runAsGroup: 10001}
      terminationGracePeriodSeconds: 300   # SIGTERM: finish and report the running tasks
      containers:
        - name: worker
          image: vcp:0.1.0
          imagePullPolicy: IfNotPresent
          # Each worker serves its cached pieces to the others on 7879, at its pod's address.
          args: ["worker", "--coordinator", "http://vcp-coordinator:7878",
                 "--token-file", "/etc/vcp/token",
                 "--listen", "0.0.0.0:7879", "--advertise", "http://$(POD_IP):7879",
                 "--cache-dir", "/var/lib/vcp/cache"]
          ports:
            - {name: pieces, containerPort: 7879}
          env:
            - {name: RUST_LOG, value: info}
            - name: POD_IP
              valueFrom:
                fieldRef: {fieldPath: status.podIP}
            # One task per requested core.
            - name: VCP_THREADS
              valueFrom:
                resourceFieldRef: {resource: requests.cpu, divisor: "1"}
          volumeMounts:
            - {name: token, mountPath: /etc/vcp, readOnly: true}
            - {name: cache, mountPath: /var/lib/vcp/cache}
          resources:
            requests: {cpu: "2", memory: 2Gi}
      volumes:
        - name: token
          secret: {secretName: vcp-token}
        - name: cache
          emptyDir: {}
