"""Code the compact-nlu services share: vocabulary, key space, message codecs,
site and world-model types, configuration. Never imports zenoh except in ``zenoh_config``."""
