"""Code the compact-nlu services share: vocabulary, key space, message codecs, perception
modes, coded errors, site and world-model types, configuration and the services' query loop.
Never imports zenoh except in ``zenoh_config``."""
