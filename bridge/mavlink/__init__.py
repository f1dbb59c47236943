"""MAVLink: the one link module (pymavlink), pure codecs, signing keys."""
