"""LIBERO simulator access. All imports of robosuite / LIBERO / MuJoCo stay in this package."""
