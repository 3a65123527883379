"""One module per command: plain functions that read their inputs through ``formats``,
call the numerical core and write their outputs through ``formats``. A stage imports no
other stage, except the pipeline and the sweep, which run the others in order."""
