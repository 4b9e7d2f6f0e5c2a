# Debian's Prometheus server (apt-get install prometheus) FROM scratch. The build context is the tree
# deploy/build-images.sh stages: /bin/prometheus, the shared libraries ldd lists for it, and
# deploy/prometheus/prometheus.yml. Debian's web UI assets are not included: the HTTP API (/api/v1) is
# what Grafana and tests/compose.sh use.
FROM scratch
COPY rootfs/ /
COPY --chown=65534:65534 data/ /prometheus/
USER 65534:65534
WORKDIR /prometheus
EXPOSE 9090
ENTRYPOINT ["/bin/prometheus"]
CMD ["--config.file=/etc/prometheus/prometheus.yml", "--storage.tsdb.path=/prometheus", "--web.listen-address=0.0.0.0:9090"]
