"""The Zenoh router (rendezvous point of a deployment)."""
