# The root of every imap config. Every key, its type, default and range is a field of the schema,
# imap/schema.py's RunConfig (stored in Hydra's ConfigStore as imap_schema): a key that is not there
# is an error. Config files (this one included) only override it.
defaults:
  - imap_schema
  - _self_
name: base
