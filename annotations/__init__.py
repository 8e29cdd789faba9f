"""The annotation store and its file formats.

`annotations.schemas` holds the typed objects that cross every boundary (HTTP, database, files);
`annotations.store` keeps projects, images, annotation revisions, cached predictions, jobs and users
in a SQL database (SQLite by default, PostgreSQL too); `annotations.formats` reads and writes the
reference, LabelMe and CVAT formats. Nothing here imports the web stack.
"""
