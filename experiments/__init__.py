"""The paper's experiments and the tools they share: local deployments of the real services,
recorded routes, Tables 1-2, figures."""
