"""The INTERACTION dataset: its track CSVs (:mod:`.reader`) and its layout (:mod:`.layout`:
``[ingest] layout = "interaction"``). Its lanelet2 maps are read by the general map code,
:mod:`bayesbrt_cli.interaction.lanelet_map`."""
