from geosigns.cli import main

main()
