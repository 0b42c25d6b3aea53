"""TLS for the deployment: test certificates (:mod:`deploy.tls.certs`) and the Zenoh
settings that use them (:mod:`deploy.tls.settings`)."""
