---
# Spreads connections over the ready aquadepth pods (pods that are warming or draining are
# not endpoints). Port 8080 as in the container, so URLs are the same as with Docker.
apiVersion: v1
kind: Service
metadata:
  name: aquadepth
  labels:
    app.kubernetes.io/name: aquadepth
spec:
  type: ClusterIP
  selector:
    app.kubernetes.io/name: aquadepth
  ports:
    - name: http
      port: 8080
      targetPort: http
      protocol: TCP
