# Each replica owns the sessions created on it, stored on its own volume, and
# reloads them (same ids) when it restarts.
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: reward-critic
  labels:
    app.kubernetes.io/name: reward-critic
spec:
  serviceName: reward-critic
  replicas: 2
  podManagementPolicy: Parallel
  selector:
    matchLabels:
      app.kubernetes.io/name: reward-critic
  template:
    metadata:
      labels:
        app.kubernetes.io/name: reward-critic
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "9090"
    spec:
      # SIGTERM: health goes NOT_SERVING, calls drain (REWARD_CRITIC_SHUTDOWN_TIMEOUT),
      # then every session is stored; leave time for a training round in flight.
      terminationGracePeriodSeconds: 45
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
      containers:
        - name: server
          image: reward-critic:latest
          imagePullPolicy: IfNotPresent
          env:
            - name: REWARD_CRITIC_LISTEN
              value: "0.0.0.0:50051"
            - name: REWARD_CRITIC_DATA_DIR
              value: /data
            - name: REWARD_CRITIC_METRICS_LISTEN
              value: "0.0.0.0:9090"
            - name: REWARD_CRITIC_AUTH_TOKEN_FILE
              value: /etc/reward-critic/tokens.txt
            - name: REWARD_CRITIC_SHUTDOWN_TIMEOUT
              value: "30"
            # One server, many tokens: no tenant takes every slot or every training turn.
            - name: REWARD_CRITIC_MAX_SESSIONS_PER_TENANT
              value: "250"
            - name: REWARD_CRITIC_MAX_ROUNDS_PER_TENANT
              value: "2"
            # Sessions without a call for 5 min leave memory (read back on their next call);
            # sessions of jobs that never deleted theirs go after 30 days without a call.
            - name: REWARD_CRITIC_SESSION_IDLE_UNLOAD
              value: "300"
            - name: REWARD_CRITIC_SESSION_TTL
              value: "2592000"
            # Mutual TLS instead of (or beside) tokens: mount a certificate, its key and the
            # client CA from a Secret and set REWARD_CRITIC_TLS_CERT, REWARD_CRITIC_TLS_KEY and
            # REWARD_CRITIC_TLS_CLIENT_CA (deploy/README.md, "TLS"); then replace the gRPC
            # probes below with exec probes.
            - name: REWARD_CRITIC_LOG_FORMAT
              value: json
          ports:
            - name: grpc
              containerPort: 50051
            - name: metrics
              containerPort: 9090
          # Kubernetes gRPC probes send no token and no TLS; the health service needs neither.
          startupProbe:
            grpc:
              port: 50051
            periodSeconds: 2
            failureThreshold: 60
          readinessProbe:
            grpc:
              port: 50051
              service: reward_critic.v1.RewardCritic
            periodSeconds: 5
          livenessProbe:
            grpc:
              port: 50051
            periodSeconds: 10
            failureThreshold: 6
          resources:
            requests:
              cpu: "2"
              memory: 2Gi
            limits:
              memory: 4Gi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: data
              mountPath: /data
            - name: tokens
              mountPath: /etc/reward-critic
              readOnly: true
      volumes:
        - name: tokens
          secret:
            secretName: reward-critic-tokens
  volumeClaimTemplates:
    - metadata:
        name: data
      spec:
        accessModes: ["ReadWriteOnce"]
        resources:
          requests:
            storage: 10Gi
