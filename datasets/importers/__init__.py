"""Importers of real data into RECORDING.md folders: ``ob_gins_vlp`` (photodiode VLP + IMU on a
cart) and ``indoor_competition`` (smartphone walks)."""
