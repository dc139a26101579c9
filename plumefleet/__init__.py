"""The ``plumefleet`` command line: the ground station's and the vehicle's sub-commands under
one entry point (plumefleet/cli.py). The only part that imports both gcs/ and sitl/."""
