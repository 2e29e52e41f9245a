# One class of a classifier: numeric id and name.
uint16 class_id
string class_name
