# The concerto binary FROM scratch. The build context is the tree deploy/build-images.sh stages: the
# release binary plus exactly the shared libraries ldd lists for it. Build with deploy/build-images.sh.
FROM scratch
COPY rootfs/ /
# The learner's data directory (experiments, policy stores, checkpoints, write-ahead logs); a named
# volume mounted here starts with this ownership.
COPY --chown=10001:10001 data/ /data/
USER 10001:10001
WORKDIR /data
EXPOSE 50051 9100
ENTRYPOINT ["/usr/local/bin/concerto"]
CMD ["--help"]
