# python scripts/diagnose.py run_dir=DIR | char=思 simulated=SIM observed=SCAN | scans=SCANS.yaml
# Every key is in the schema, torchcalli.jobs.DiagnoseJobConfig.
defaults:
  - diagnose_schema
  - _self_
