"""flutter-env: the two-plate wing of Langthjem & Sugiyama (2011) as a control benchmark."""
