"""The MAVLink wire: typed messages, the codec, signing, and their generators."""
