# Env workers as processes of this machine (the default of base.yaml).
backend: local
address: null
