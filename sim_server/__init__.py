"""shearloop simulation server: the particle engine and (later) its Zenoh service."""
