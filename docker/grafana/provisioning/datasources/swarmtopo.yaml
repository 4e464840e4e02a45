# The Infinity datasource, pointed at the swarmtopo service of compose.yaml. Panel queries give
# paths relative to this URL.
apiVersion: 1
datasources:
  - name: swarmtopo
    uid: swarmtopo
    type: yesoreyeram-infinity-datasource
    access: proxy
    url: http://swarmtopo:8080
    isDefault: true
    jsonData:
      allowedHosts:
        - http://swarmtopo:8080
      # With SWARMTOPO_READ_TOKEN set on the server:
      # auth_method: bearerToken
    # secureJsonData:
    #   bearerToken: change-me-too
