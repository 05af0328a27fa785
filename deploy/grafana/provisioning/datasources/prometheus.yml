# The Prometheus of docker-compose's "monitoring" profile, under the uid the dcmonitor
# dashboard refers to.
apiVersion: 1
datasources:
  - name: Prometheus (dcmonitor)
    uid: dcmonitor-prometheus
    type: prometheus
    access: proxy
    url: http://prometheus:9090
    isDefault: true
    editable: false
