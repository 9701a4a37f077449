# Headless Service: gives every replica a stable DNS name,
#   reward-critic-<k>.reward-critic.<namespace>.svc.cluster.local:50051
# which is the home address of the sessions created on it (see deploy/README.md).
apiVersion: v1
kind: Service
metadata:
  name: reward-critic
  labels:
    app.kubernetes.io/name: reward-critic
spec:
  clusterIP: None
  selector:
    app.kubernetes.io/name: reward-critic
  ports:
    - name: grpc
      port: 50051
      targetPort: grpc
      appProtocol: grpc
    - name: metrics
      port: 9090
      targetPort: metrics
