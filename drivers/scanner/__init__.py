"""Shell scanners: an OPC UA client (``opcua``) and the 4-20 mA sector outputs (``sectors``)."""
