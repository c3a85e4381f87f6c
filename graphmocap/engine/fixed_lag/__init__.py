"""The fixed-lag smoother: tracker, chain window over ISAM2, information-form mirror, whole-take recorder."""
