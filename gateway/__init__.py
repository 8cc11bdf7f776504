"""gateway: the bus side of vdyn -- DBC codec with E2E, input checks, the deterministic frame
processor, replay, and the live service (daemon, Zenoh, systemd). Never imports hil/."""
