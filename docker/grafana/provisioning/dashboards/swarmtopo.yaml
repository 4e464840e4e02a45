apiVersion: 1
providers:
  - name: swarmtopo
    folder: swarmtopo
    type: file
    options:
      path: /var/lib/grafana/dashboards
