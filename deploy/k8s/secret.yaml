# Bearer tokens, one per line. Replace before applying, e.g.
#   kubectl create secret generic reward-critic-tokens --from-file=tokens.txt=./tokens.txt
apiVersion: v1
kind: Secret
metadata:
  name: reward-critic-tokens
  labels:
    app.kubernetes.io/name: reward-critic
type: Opaque
stringData:
  tokens.txt: |
    # one token per line
    replace-me-with-a-long-random-token
