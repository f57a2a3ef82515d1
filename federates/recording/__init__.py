"""Recording: the recorder batch format the federates send, the MCAP log (writer, reader, export, schemas),
a log read back as each federate's recorded steps (for replay), as pandas DataFrames (`tables`), and followed
while it is written (`follow`).

Pure data handling: nothing here talks to the bus or launches a process.
"""
