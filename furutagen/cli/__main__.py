"""``python -m furutagen.cli``."""
from furutagen.cli import main

main()
