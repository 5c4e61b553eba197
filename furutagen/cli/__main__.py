"""``python -m furutagen.cli``."""
from furutagen.cli import main

if __name__ == "__main__":   # importing the module (the API reference does) must not run the CLI
    main()
