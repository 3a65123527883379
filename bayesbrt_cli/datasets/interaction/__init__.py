"""The INTERACTION dataset: its track CSVs (:mod:`.reader`), its lanelet2 maps
(:mod:`.lanelet_map`) and its layout (:mod:`.layout`: ``[ingest] layout = "interaction"``)."""
