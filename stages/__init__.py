"""Pipeline stages, one module per stage; each exports ``Config``, ``run`` and ``preview``."""
