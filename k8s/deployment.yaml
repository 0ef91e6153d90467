---
# aquadepth: each pod is one machine's worth of queues and ONNX Runtime sessions, sized from
# its CPU limit; the Service spreads connections over pods and the HPA (hpa.yaml) adds pods.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: aquadepth
  labels:
    app.kubernetes.io/name: aquadepth
    app.kubernetes.io/component: inference
spec:
  # No `replicas`: the HorizontalPodAutoscaler owns the count, and a value here would reset
  # it on every `kubectl apply`.
  revisionHistoryLimit: 5
  selector:
    matchLabels:
      app.kubernetes.io/name: aquadepth
  strategy:
    type: RollingUpdate
    rollingUpdate:
      # Bring a new pod to Ready before an old one goes: capacity never dips in a rollout.
      maxSurge: 1
      maxUnavailable: 0
  template:
    metadata:
      labels:
        app.kubernetes.io/name: aquadepth
        app.kubernetes.io/component: inference
      annotations:
        # For Prometheus' common `kubernetes-pods` scrape job (and so the queue-depth HPA).
        prometheus.io/scrape: "true"
        prometheus.io/port: "8080"
        prometheus.io/path: "/metrics"
    spec:
      # The service never talks to the Kubernetes API.
      automountServiceAccountToken: false
      # Service links would inject <SERVICE>_SERVICE_HOST, <SERVICE>_PORT, ... for the
      # Service named aquadepth: variables under the AQUADEPTH_ prefix that the binary owns.
      enableServiceLinks: false
      # Above AQUADEPTH_SHUTDOWN_GRACE_S (25, configmap.yaml) plus the preStop pause (5), so
      # that the drain finishes before the kubelet sends SIGKILL.
      terminationGracePeriodSeconds: 45
      securityContext:
        runAsNonRoot: true
        # The image's user (docker/Dockerfile: USER 10001:10001).
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      # One pod per node where possible: pods on the same node would share its cores.
      topologySpreadConstraints:
        - maxSkew: 1
          topologyKey: kubernetes.io/hostname
          whenUnsatisfiable: ScheduleAnyway
          labelSelector:
            matchLabels:
              app.kubernetes.io/name: aquadepth
          matchLabelKeys:
            - pod-template-hash
      containers:
        - name: aquadepth
          image: aquadepth:0.1.0
          imagePullPolicy: IfNotPresent
          args: ["serve"]
          ports:
            - name: http
              containerPort: 8080
              protocol: TCP
          envFrom:
            - configMapRef:
                name: aquadepth
          env:
            # Per pool (the CPU pool and each model's session pool) one worker per CPU of
            # the limit, each session with one ORT intra-op thread: workers x intra_threads
            # = the limit, so one busy model fills the pod's CPUs without oversubscribing
            # them. A fractional limit is rounded up. Several busy models: k8s/README.md.
            - name: AQUADEPTH_WORKERS
              valueFrom:
                resourceFieldRef:
                  containerName: aquadepth
                  resource: limits.cpu
                  divisor: "1"
            - name: AQUADEPTH_INTRA_THREADS
              value: "1"
          # requests = limits with whole CPUs: Guaranteed QoS, so the static CPU manager
          # policy can give the pod exclusive cores. Memory: see k8s/README.md.
          resources:
            requests:
              cpu: "2"
              memory: 2Gi
            limits:
              cpu: "2"
              memory: 2Gi
          # Model loading and warm-up: /readyz turns 200 once every configured model is
          # loaded and warmed. Liveness and readiness start only after this succeeds; a pod
          # that cannot warm up within 5 minutes (60 x 5 s) is restarted.
          startupProbe:
            httpGet:
              path: /readyz
              port: http
            periodSeconds: 5
            timeoutSeconds: 2
            failureThreshold: 60
          # Out of the Service while not ready: warming, draining after SIGTERM, or a
          # configured model failed to load (the 503 body says which and why).
          readinessProbe:
            httpGet:
              path: /readyz
              port: http
            periodSeconds: 5
            timeoutSeconds: 2
            failureThreshold: 2
          # /healthz answers from the async reactor, never behind the inference queues, so
          # a busy pod is not mistaken for a hung one.
          livenessProbe:
            httpGet:
              path: /healthz
              port: http
            periodSeconds: 10
            timeoutSeconds: 2
            failureThreshold: 3
          lifecycle:
            # Endpoints drop a terminating pod asynchronously: keep serving for 5 s so that
            # Services and ingresses stop routing here before SIGTERM starts the drain.
            # Kubernetes' own sleep action (1.30+), no shell or binary needed in the image.
            preStop:
              sleep:
                seconds: 5
          securityContext:
            allowPrivilegeEscalation: false
            privileged: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          # A UDepth export mounts read-only at /models/udepth, beside the image's
          # /models/prior (a PersistentVolumeClaim or an image volume: k8s/README.md).
          volumeMounts:
            # The only writable path: scratch space for ONNX Runtime and libraries that
            # expect a writable /tmp on a read-only root filesystem.
            - name: tmp
              mountPath: /tmp
      volumes:
        - name: tmp
          emptyDir:
            sizeLimit: 64Mi
